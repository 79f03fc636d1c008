"""The experimenter's console in the browser (``/console/``; sign-in at ``/console/sign-in``).

Sign-in with the admin token; studies, recruitment and preview; live progress; a live view of any participant's
scene and the replay of any logged trial; export, withdrawal and the analysis. The bearer-token API under
``/admin/…`` (``server/api/admin.py``) stays as it is for scripts.
"""

from __future__ import annotations

from fastapi import APIRouter

from server.console import participants, signin, studies, watch
from server.console.runtime import Console

router = APIRouter()
for part in (signin, studies, participants, watch):
    router.include_router(part.router)

__all__ = ["Console", "router"]
