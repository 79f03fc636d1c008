"""The console's viser connections: a live view of a participant, or the replay of a logged trial.

A console page writes its ticket (``console:…``, :func:`server.console.auth.ticket`) where a participant's page writes
its token; the scene server hands such a connection here (``SceneServer._connect``). Each viewer runs on its own
thread and reads only the database: nothing of it touches a participant's session, lock or scene.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from typing import TYPE_CHECKING

import viser

from server.console.auth import TICKET_PREFIX, read_ticket
from server.platform import Platform
from server.scene.participant import mark_ready
from server.settings import Settings

if TYPE_CHECKING:
    from server.console.imports import Imports

log = logging.getLogger("ioda.console")
EXPIRED = "**This view has expired.** Reload the console page to open it again."


class ViewerThread:
    """A viewer's loop on its own thread; :meth:`stop` ends it."""

    def __init__(self, client: viser.ClientHandle) -> None:
        self.client = client
        self.stopped = threading.Event()
        self._thread = threading.Thread(target=self._guarded, name=f"console-{client.client_id}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self.stopped.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(5)

    def _guarded(self) -> None:
        try:
            self.run()
        except Exception:  # a viewer's bug must never reach anyone else; its page says so
            log.exception("console viewer %s failed", self.client.client_id)
            with contextlib.suppress(Exception):
                self.client.gui.add_markdown("Something went wrong in this view. Reload the page.")

    def run(self) -> None:
        raise NotImplementedError


class Viewers:
    """Every console viewer of this instance."""

    def __init__(self, platform: Platform, settings: Settings, opener: Imports) -> None:
        self.platform = platform
        self.settings = settings
        self.opener = opener
        """Opens a replay's trial, from the platform's database or a file loaded into the console."""
        self._lock = threading.Lock()
        self._by_client: dict[int, ViewerThread] = {}

    def attach(self, server: viser.ViserServer) -> None:
        server.on_client_disconnect(self._gone)

    @staticmethod
    def claims(token: str | None) -> bool:
        """Whether a connection's localStorage value is a console ticket rather than a participant's token."""
        return bool(token) and str(token).startswith(TICKET_PREFIX)

    def connect(self, client: viser.ClientHandle, token: str) -> None:
        """A console page's scene connected (on viser's thread pool): start what its ticket asks for."""
        from server.console.live import LiveView
        from server.console.replay import Replay

        target = read_ticket(self.settings, self.platform, token)
        viewer: ViewerThread | None = None
        if target is not None and target.get("mode") == "live":
            viewer = LiveView(client, self.platform, int(str(target["participant"])))
        elif target is not None and target.get("mode") == "replay":
            trial = self.opener.trial(str(target["source"]), int(str(target["trial"])))
            viewer = Replay(client, trial, self.opener.threshold(trial) if trial else None)
        if viewer is None:
            mark_ready(client.gui)
            client.gui.add_markdown(EXPIRED)
            return
        with self._lock:
            self._by_client[client.client_id] = viewer
        viewer.start()

    def _gone(self, client: viser.ClientHandle) -> None:
        with self._lock:
            viewer = self._by_client.pop(client.client_id, None)
        if viewer is not None:
            viewer.stop()

    @property
    def count(self) -> int:
        with self._lock:
            return len(self._by_client)

    def stop(self) -> None:
        with self._lock:
            viewers = list(self._by_client.values())
            self._by_client.clear()
        for viewer in viewers:
            viewer.stop()
