"""A visitor who opened a join link but has not consented yet: a cookie, not a participant.

A bare ``GET /join/<slug>`` (a link previewer, a crawler, a double click) must hold nothing in the Latin square.
So the join link only remembers, in a cookie, which study was opened and with which Prolific ids; the
participant and their counterbalancing seat are created when the visitor consents, the first step a person
must act on. A visitor who declines is recorded as an anonymous ``declined`` event of the study.

The cookie grants nothing: forging one is the same as opening the join link with those ids.
"""

from __future__ import annotations

import base64
import binascii
import json
from dataclasses import asdict, dataclass

from server.db.crud import ProlificIds

ARRIVAL_COOKIE = "ioda_arrival"
ARRIVAL_MAX_AGE_S = 24 * 3600
"""A visitor who has not consented within a day starts again from the link."""


@dataclass(frozen=True)
class Arrival:
    slug: str
    prolific: ProlificIds | None = None

    def encode(self) -> str:
        data = {"slug": self.slug, "prolific": asdict(self.prolific) if self.prolific else None}
        # No "=" padding: a cookie value with "=" gets quoted, and some clients mangle quoted cookies.
        return base64.urlsafe_b64encode(json.dumps(data, separators=(",", ":")).encode()).decode().rstrip("=")

    @classmethod
    def decode(cls, text: str | None) -> Arrival | None:
        """The cookie's arrival, or None for a missing or malformed one (a new visitor, never an error)."""
        if not text or len(text) > 2048:
            return None
        try:
            data = json.loads(base64.urlsafe_b64decode(text.encode() + b"=" * (-len(text) % 4)))
            slug = data["slug"]
            ids = data.get("prolific")
            if not isinstance(slug, str) or not (ids is None or isinstance(ids, dict)):
                return None
            prolific = ProlificIds(**ids) if ids else None  # the same checks as the link's own ids
        except (ValueError, TypeError, KeyError, binascii.Error, RecursionError):
            return None
        return cls(slug, prolific)
