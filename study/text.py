"""What text the platform accepts from outside, the same on SQLite and PostgreSQL.

Printable Unicode that UTF-8 can carry, with tabs and line breaks. Refused: NUL (PostgreSQL cannot store it in a
text column), the other C0 control characters and DEL (never typed by a person), and lone UTF-16 surrogates
(JSON's ``"\\ud800"`` decodes to one; no database can encode it). One rule for every field a person or a link can
fill in: questionnaire answers, Prolific ids, study files.
"""

from __future__ import annotations

import re

_REFUSED = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f\ud800-\udfff]")


class TextError(ValueError):
    """Text the platform does not store; the message names the field and the character."""


def check_text(text: str, what: str) -> str:
    """``text`` unchanged, or :class:`TextError` naming ``what`` and the first refused character."""
    found = _REFUSED.search(text)
    if found is None:
        return text
    char = found.group()
    kind = "a lone surrogate" if "\ud800" <= char <= "\udfff" else "a control character"
    raise TextError(
        f"{what}: {kind} (U+{ord(char):04X}) at character {found.start() + 1}; only printable text, tabs and line "
        "breaks are accepted"
    )
