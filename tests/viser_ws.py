"""A headless stand-in for a browser tab: talks viser's websocket protocol (the same bytes the page sends)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np
import viser
import zstandard
from viser import _messages
from websockets.sync.client import connect
from websockets.typing import Subprotocol


def decode_frame(raw: bytes, dctx: zstandard.ZstdDecompressor | None = None) -> list[dict[str, Any]]:
    """The messages of one server → page websocket frame (16-byte header, zstd msgpack, raw buffers).

    Arrays travel after the compressed part, each 8-byte aligned, and the messages hold placeholders
    ``{"__binary_index": i, "dtype": ...}`` for them: these come back as flat numpy arrays (the shape is
    the message type's to know, e.g. (N, 2, 3) for line segments).
    """
    inner_len = int.from_bytes(raw[:8], "little")
    comp_len = int.from_bytes(raw[8:16], "little")
    inner = (dctx or zstandard.ZstdDecompressor()).decompress(raw[16 : 16 + comp_len], max_output_size=inner_len)
    payload = msgspec.msgpack.decode(inner)
    offsets, at = [], 16 + comp_len
    for n in payload.get("binaryBufferLengths", ()):
        at += (8 - at % 8) % 8
        offsets.append((at, n))
        at += n

    def resolve(value: Any) -> Any:
        if isinstance(value, dict):
            if "__binary_index" in value and "dtype" in value:
                start, n = offsets[value["__binary_index"]]
                dtype = np.dtype(value["dtype"])
                return np.frombuffer(raw, dtype=dtype, count=n // dtype.itemsize, offset=start)
            return {k: resolve(v) for k, v in value.items()}
        if isinstance(value, list):
            return [resolve(v) for v in value]
        return value

    return resolve(payload["messages"])


class WsTab:
    """One connected tab: receives every message the server sends and can send the page's messages."""

    def __init__(self, port: int) -> None:
        """Connect to ``ws://127.0.0.1:port`` with viser's version subprotocol."""
        self.ws = connect(
            f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol(f"viser-v{viser.__version__}")], max_size=None
        )
        self.messages: list[dict[str, Any]] = []
        self.frames: list[tuple[float, int]] = []
        """(arrival time [s], bytes) of every websocket frame."""
        self._lock = threading.Lock()
        self._dctx = zstandard.ZstdDecompressor()
        self._thread = threading.Thread(target=self._recv_loop, daemon=True)
        self._thread.start()
        # The page announces its camera first; viser counts a client as connected from then on.
        self.send(
            _messages.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0), position=(-1.0, 0.0, 1.8), fov=1.0, near=0.01, far=100.0,
                image_height=720, image_width=1280, look_at=(0.7, 0.0, 0.7), up_direction=(0.0, 0.0, 1.0),
            )
        )  # fmt: skip

    def _recv_loop(self) -> None:
        try:
            for raw in self.ws:
                assert isinstance(raw, bytes)
                batch = decode_frame(raw, self._dctx)
                with self._lock:
                    self.frames.append((time.monotonic(), len(raw)))
                    self.messages.extend(batch)
        except Exception:  # connection closed
            return

    def send(self, message: _messages.Message) -> None:
        """Send a client → server message, serialised as the page does."""
        self.ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    def click_button(self, handle: viser.GuiButtonHandle | viser.GuiButtonGroupHandle, value: Any = True) -> None:
        """What the page sends when a button (or a button-group option) is clicked."""
        self.send(_messages.GuiUpdateMessage(handle._impl.uuid, {"value": value}))

    def set_value(self, handle: Any, value: Any) -> None:
        """What the page sends when an input (slider, dropdown, checkbox) changes."""
        self.send(_messages.GuiUpdateMessage(handle._impl.uuid, {"value": value}))

    def click_scene(self, ray_origin: tuple[float, float, float], ray_direction: tuple[float, float, float]) -> None:
        """A click on the canvas: the page casts the ray from the camera through the pixel."""
        self.send(
            _messages.ScenePointerMessage(
                event_type="click",
                ray_origin=ray_origin,
                ray_direction=ray_direction,
                screen_pos=((0.5, 0.5),),
                modifier=None,
            )
        )

    def drag_handle(self, name: str, position: tuple[float, float, float]) -> None:
        """A drag of a transform-controls handle to a new position."""
        self.send(_messages.TransformControlsUpdateMessage(name=name, wxyz=(1.0, 0.0, 0.0, 0.0), position=position))

    def of_type(self, type_name: str) -> list[dict[str, Any]]:
        """Received messages of one type, oldest first."""
        with self._lock:
            return [m for m in self.messages if m["type"] == type_name]

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
        """Poll until ``predicate()`` holds."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        """Close the tab."""
        self.ws.close()
        self._thread.join(timeout=2.0)
