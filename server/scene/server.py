"""The viser scene server: who is connected, as which participant, and which tab owns them.

viser gives no authentication hook and no URL: a connection is identified by the participant's
token, which the page wrote into viser's localStorage before opening the scene. Without a valid
token a connection gets one sentence and nothing of any study. A newer tab takes over: the older
one is told so and its scene stops before the new one starts, so one trial never runs twice.
"""

from __future__ import annotations

import contextlib
import io
import logging
import sys
import threading

import viser

from server.platform import Platform, PlatformError
from server.scene.clock import Clocks
from server.scene.participant import ParticipantScene, mark_ready
from server.settings import Settings

log = logging.getLogger("ioda.scene")
TOKEN_KEY = "ioda-token"
"""viser stores it in the browser as ``localStorage["viser-user:ioda-token"]``."""
NO_ACCESS = "This page shows a study only when opened from your personal study link."
TAKEN_OVER = "**This session continues in another tab or window.** You can close this one."
RESTARTING = "**The study server is restarting.** Keep this page open or reload in a minute: you will resume here."
PAUSED_NOTE = "The study server is restarting. Keep this page open: you will continue where you left off."


class SceneServer:
    def __init__(self, platform: Platform, settings: Settings) -> None:
        self.platform = platform
        self.settings = settings
        self.server: viser.ViserServer | None = None
        self._lock = threading.Lock()
        self._by_participant: dict[int, ParticipantScene] = {}
        self._by_client: dict[int, ParticipantScene] = {}
        self.clocks = Clocks()
        self._paused: str | None = None
        """Set by :meth:`pause`: the message a connection gets instead of a scene."""

    def start(self) -> None:
        # The clock wakes 20 times a second; with the default 5 ms GIL switch interval a busy event
        # loop can hold it back by whole switch intervals. 1 ms keeps its jitter low.
        sys.setswitchinterval(0.001)
        # Loopback only: participants reach it through the app's /scene/ws proxy, which checks the token. viser
        # prints a banner with that loopback address whatever `verbose` says: nobody should open it, so it is
        # swallowed (`ioda serve` prints the addresses people use).
        with contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host="127.0.0.1", port=self.settings.viser_port, verbose=False)
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    def stop(self) -> None:
        with self._lock:
            scenes = list(self._by_client.values())
        for scene in scenes:
            scene.stop(RESTARTING)
        self.clocks.stop()
        if self.server is not None:
            self.server.stop()

    def pause(self, message: str = RESTARTING) -> int:
        """Stop every participant's scene, telling them the study pauses and resumes; how many were told.

        For a graceful shutdown: their trials stop ticking (so every step is already with the writer), and a
        connection arriving meanwhile gets the message instead of a scene. A restarted server resumes them.
        """
        self._paused = message
        with self._lock:
            scenes = list(self._by_client.values())
        for scene in scenes:  # tell everyone first, then wait: one slow scene must not delay the others' notice
            scene.stop(message, timeout=0.0)
            with contextlib.suppress(Exception):  # a client already gone has nothing left to be told
                scene.client.add_notification("The study pauses for a moment", PAUSED_NOTE, loading=True)
        for scene in scenes:
            scene.stop()
        return len(scenes)

    def drop(self, participant_id: int, message: str) -> None:
        """Stop a participant's scene (withdrawn), telling them why; their later disconnect records nothing."""
        with self._lock:
            scene = self._by_participant.pop(participant_id, None)
            if scene is not None:
                self._by_client.pop(scene.client.client_id, None)
        if scene is not None:
            scene.stop(message)

    @property
    def scenes(self) -> list[ParticipantScene]:
        """The connected participants' scenes (tests read the server-side camera through them)."""
        with self._lock:
            return list(self._by_client.values())

    def _connect(self, client: viser.ClientHandle) -> None:
        if self._paused is not None:
            mark_ready(client.gui)
            client.gui.add_markdown(self._paused)
            return
        try:
            token = client.local_storage.get_item(TOKEN_KEY, timeout=10.0)
        except (RuntimeError, TimeoutError):
            token = None
        viewers = getattr(self, "viewers", None)  # the experimenter's console (server.console.viewer.Viewers)
        if viewers is not None and viewers.claims(token):
            viewers.connect(client, token)  # a console page's view: never a participant's session
            return
        try:
            if not token:
                raise PlatformError("no token", 401)
            with self.platform.live(token) as live:
                pid = live.session.participant.id
        except PlatformError:
            mark_ready(client.gui)
            client.gui.add_markdown(NO_ACCESS)
            return
        scene = ParticipantScene(client, self.platform, live, self.clocks)
        with self._lock:
            old = self._by_participant.get(pid)
            self._by_participant[pid] = scene
            self._by_client[client.client_id] = scene
        if old is not None:
            old.stop(TAKEN_OVER)  # joins its thread: the old tab's trial has stopped ticking
            self.platform.store.record_event("takeover", pid, str(old.client.client_id), by=str(client.client_id))
        live.client_id = str(client.client_id)
        self.platform.store.record_event("connect", pid, str(client.client_id))
        scene.start()

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            scene = self._by_client.pop(client.client_id, None)
            if scene is None:
                return
            pid = scene.live.session.participant.id
            owner = self._by_participant.get(pid) is scene
            if owner:
                del self._by_participant[pid]
        scene.stop()
        if owner:
            scene.live.client_id = None
        self.platform.store.record_event("disconnect", pid, str(client.client_id))
