"""The participant flow (CONSORT style): who declined, consented, abandoned, withdrew, completed, and who
the analyses leave out and why.

A participant (and their seat) exists from consent on: a join link opened and left, or declined, creates
nobody. A visitor who declines leaves an anonymous ``declined`` event naming the study. Withdrawn participants
are deleted with their data (``DELETE /admin/participants/{id}``); what is left is the anonymous ``withdraw``
event, whose detail names the study and the status they had.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import pandas as pd

__all__ = ["participant_flow"]


def _withdrawn(events: pd.DataFrame) -> list[dict[str, Any]]:
    rows = events[events["kind"] == "withdraw"] if len(events) else events
    return [json.loads(d) if isinstance(d, str) else {} for d in rows.get("detail", [])]


def participant_flow(
    participants: pd.DataFrame,
    events: pd.DataFrame,
    measures: pd.DataFrame,
    conditions: Sequence[str],
    primary: str | None,
) -> dict[str, Any]:
    """The flow table's stages, each with its n, and the exclusions with their reasons."""
    status, phase = participants["status"].astype(str), participants["phase"].astype(str)
    withdrawn = _withdrawn(events)
    at_consent = phase == "consent"
    # declined on the consent page: visitors (an event each) and participants made without consent (a preview)
    declined = int(((status == "abandoned") & at_consent).sum()) + (
        int((events["kind"] == "declined").sum()) if len(events) else 0
    )
    stages = [
        ("decided at consent", declined + int((~at_consent).sum()) + len(withdrawn), "declined or consented"),
        ("declined consent", declined, "chose not to take part on the consent page: no data, no seat"),
        ("still at consent", int(((status == "active") & at_consent).sum()), "made without consent, not yet decided"),
        ("consented", int((~at_consent).sum()), "went past the consent page (withdrawn not included)"),
        ("abandoned", int(((status == "abandoned") & ~at_consent).sum()), "left after consenting: partial data"),
        ("in progress", int(((status == "active") & ~at_consent).sum()), "still taking part: partial data"),
        ("withdrawn", len(withdrawn), "asked for their data to be deleted: nothing of theirs is analysed"),
        ("completed", int((status == "completed").sum()), "reached the completion code"),
    ]
    with_data = set(measures["participant_id"].astype(int)) if len(measures) else set()
    excluded = []
    if declined:
        excluded.append({"reason": "declined consent: no data", "n": declined})
    if withdrawn:
        excluded.append({"reason": "withdrawn: data deleted", "n": len(withdrawn)})
    silent = set(participants.loc[~at_consent, "participant_id"].astype(int)) - with_data
    if silent:
        excluded.append({"reason": "consented but no trial or prediction under a condition yet", "n": len(silent)})
    analysed = len(with_data)
    stages.append(("analysed", analysed, "some data under a condition"))
    if primary and primary in measures and len(measures):
        have = measures.dropna(subset=[primary]).groupby("participant_id")["condition"].nunique()
        complete = int((have == len(conditions)).sum())
        lacking = analysed - complete
        if lacking:
            excluded.append(
                {
                    "reason": f"no {primary} under every condition: left out of the paired tests of it "
                    "(their data stay in the trial-level models)",
                    "n": lacking,
                }
            )
        stages.append(("analysed, primary outcome complete", complete, f"a value of {primary} under every condition"))
    return {
        "stages": [{"stage": s, "n": n, "note": note} for s, n, note in stages],
        "excluded": excluded,
        "withdrawn_status": sorted(str(w.get("status", "unknown")) for w in withdrawn),
    }
