"""A raw websocket client that speaks viser's protocol: headless participants for tests and benchmarks.

Frames from the server: [8 bytes msgpack size][8 bytes compressed size][zstd msgpack][buffers];
frames to the server: one msgpack dict with a ``type``. The first message must be the camera.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import msgspec
import viser
import zstandard
from websockets.sync.client import connect

CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": (1.0, 0.0, 0.0, 0.0),
    "position": (0.0, 0.0, 5.0),
    "fov": 0.9,
    "near": 0.01,
    "far": 100.0,
    "image_height": 720,
    "image_width": 1280,
    "look_at": (0.0, 0.0, 0.0),
    "up_direction": (0.0, 1.0, 0.0),
}


def decode(frame: bytes) -> list[dict[str, Any]]:
    inner_size = int.from_bytes(frame[:8], "little")
    packed_size = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + packed_size], max_output_size=inner_size)
    return list(msgspec.msgpack.decode(inner)["messages"])


class RawViserClient:
    """Connects, answers the token request from localStorage, and records every message received.

    With ``record=False`` (the load benchmark) frames after the token answer are read and dropped
    undecoded, as cheaply as a client can: the benchmark's own CPU would otherwise crowd the server.
    """

    def __init__(self, url: str, token: str | None, cookie: str | None = None, *, record: bool = True) -> None:
        headers = {"Cookie": cookie} if cookie else None
        self.ws = connect(
            url,
            subprotocols=[f"viser-v{viser.__version__}"],
            additional_headers=headers,
            max_size=None,
            open_timeout=10,
        )  # type: ignore[list-item]
        self.token = token
        self.record = record
        self.messages: list[dict[str, Any]] = []
        self.lock = threading.Lock()
        self.closed = threading.Event()
        self.ws.send(msgspec.msgpack.encode(CAMERA))
        self._thread = threading.Thread(target=self._recv, daemon=True)
        self._thread.start()

    def _recv(self) -> None:
        try:
            answered = False
            for frame in self.ws:
                assert isinstance(frame, bytes)
                if answered and not self.record:
                    continue
                for message in decode(frame):
                    if message.get("type") == "LocalStorageGetItemRequestMessage":
                        self.send(
                            {
                                "type": "LocalStorageGetItemResponseMessage",
                                "value": self.token,
                                "error": None,
                                "request_uuid": message["request_uuid"],
                            }
                        )
                        answered = True
                    if self.record:
                        with self.lock:
                            self.messages.append(message)
        except Exception:  # closed by either side
            pass
        finally:
            self.closed.set()

    def send(self, message: dict[str, Any]) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def close(self) -> None:
        self.ws.close()
        self._thread.join(5)

    def texts(self) -> list[str]:
        """Every markdown text the server has shown (created or updated), in order."""
        out: list[str] = []
        with self.lock:
            for m in self.messages:
                props = m.get("props") or {}
                updates = m.get("updates") or {}
                for source in (props, updates):
                    content = source.get("_markdown") if isinstance(source, dict) else None
                    if isinstance(content, str):
                        out.append(content)
        return out

    def wait_for(self, predicate: Callable[[], bool], timeout: float = 20.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.05)
        return False

    def wait_text(self, needle: str, timeout: float = 20.0) -> bool:
        return self.wait_for(lambda: any(needle in t for t in self.texts()), timeout)

    def wait_new_text(self, needle: str, after: int, timeout: float = 20.0) -> bool:
        """Like :meth:`wait_text`, for a text shown after the first ``after`` texts (``len(self.texts())``)."""
        return self.wait_for(lambda: any(needle in t for t in self.texts()[after:]), timeout)

    def button(self, label: str) -> str:
        """The uuid of the (newest) button labelled ``label``."""
        with self.lock:
            found = [
                m["uuid"]
                for m in self.messages
                if m.get("type") == "GuiButtonMessage" and (m.get("props") or {}).get("label") == label
            ]
        if not found:
            raise KeyError(f"no button {label!r} in the scene")
        return str(found[-1])

    def press(self, label: str) -> None:
        """Click a panel button, as the browser does."""
        self.send({"type": "GuiUpdateMessage", "uuid": self.button(label), "updates": {"value": True}})

    def click_plane(self, x: float, y: float, height: float = 5.0) -> None:
        """Click the scene straight above the plane point (x, y): the ray the browser sends for a click there."""
        self.click_ray((x, y, height), (0.0, 0.0, -1.0))

    def click_ray(self, origin: tuple[float, float, float], direction: tuple[float, float, float]) -> None:
        self.send(
            {
                "type": "ScenePointerMessage",
                "event_type": "click",
                "ray_origin": origin,
                "ray_direction": direction,
                "screen_pos": [[0.5, 0.5]],
                "modifier": None,
            }
        )
