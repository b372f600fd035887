"""An openpi policy server (pi0 / pi0.5 / pi0-FAST behind `scripts/serve_policy.py`) as a HiMe `Policy`.

The paper's Executor is pi0.5 served by openpi. openpi-client pins numpy<2, which this project's
stack (numpy 2) cannot take, and the protocol is small, so it is spoken here directly with
`websockets` and `msgpack`:

* connect to `ws://host:port` (optional `Authorization: Api-Key ...` header), no compression, no
  message size limit; the server first sends a msgpack dict of metadata;
* each request is one binary message: a msgpack dict of the observation (numpy arrays encoded as
  openpi's `msgpack_numpy` does: `{b"__ndarray__": True, b"data", b"dtype", b"shape"}`, never
  pickle) with the subtask as `prompt`; the reply is a msgpack dict holding `actions` (H, D) and
  `server_timing`, or, when the server's policy raised, a *text* message with the traceback,
  after which the server closes the connection.

A dropped connection is re-opened with bounded exponential backoff and the request re-sent once
(inference is stateless on the server, so a retry is safe); a server still unreachable after the
attempts, an error reply or a malformed reply raise `PolicyError`. The client is synchronous:
`infer` runs on the ChunkScheduler's worker thread, never on the event loop.
"""

from __future__ import annotations

import inspect
import logging
import time
from collections.abc import Mapping
from typing import Any

import msgpack
import numpy as np
import websockets.exceptions
from PIL import Image
from websockets.sync.client import ClientConnection, connect

from hime.errors import PolicyError
from hime.schema import ACTION_DIM, Observation

log = logging.getLogger(__name__)

DEFAULT_IMAGE_KEYS: dict[str, str] = {"front": "observation/image", "wrist": "observation/wrist_image"}
"""The LIBERO example's keys (224x224 uint8), which a pi0.5 fine-tune for a two-camera arm follows."""
DEFAULT_STATE_KEY = "observation/state"

# websockets >= 15 honours HTTP(S)_PROXY by default (a robot talks to its policy server directly);
# websockets >= 17 wants `legacy=True` for a connection that is not a context manager.
_CONNECT_PARAMS = inspect.signature(connect).parameters
_CONNECT_KW: dict[str, Any] = {k: v for k, v in (("proxy", None), ("legacy", True)) if k in _CONNECT_PARAMS}


# --- msgpack with numpy arrays, as openpi_client.msgpack_numpy ----------------------------------

def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind in "VOc":
        raise TypeError(f"unsupported dtype for the openpi wire format: {obj.dtype}")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": np.ascontiguousarray(obj).tobytes(),
                b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot encode {type(obj).__name__} for the openpi wire format")


def _field(obj: dict[Any, Any], name: str) -> Any:
    """openpi packs its tags as bytes; other implementations as str: accept both."""
    return obj[name.encode()] if name.encode() in obj else obj[name]


def _decode(obj: dict[Any, Any]) -> Any:
    if b"__ndarray__" in obj or "__ndarray__" in obj:
        dtype = np.dtype(_field(obj, "dtype"))
        return np.frombuffer(_field(obj, "data"), dtype=dtype).reshape(_field(obj, "shape")).copy()
    if b"__npgeneric__" in obj or "__npgeneric__" in obj:
        return np.dtype(_field(obj, "dtype")).type(_field(obj, "data"))
    return obj


def packb(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_encode)


def unpackb(data: bytes) -> Any:
    return msgpack.unpackb(data, object_hook=_decode)


def resize_with_pad(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Letterbox to (height, width) keeping the aspect ratio, as openpi_client.image_tools does."""
    h, w = image.shape[:2]
    if (h, w) == (height, width):
        return image
    scale = min(height / h, width / w)
    nh, nw = max(1, round(h * scale)), max(1, round(w * scale))
    resized = np.asarray(Image.fromarray(image).resize((nw, nh), Image.Resampling.BILINEAR))
    out = np.zeros((height, width, 3), dtype=np.uint8)
    top, left = (height - nh) // 2, (width - nw) // 2
    out[top:top + nh, left:left + nw] = resized
    return out


class OpenPIPolicy:
    """A client of one openpi websocket policy server.

    `image_keys` maps HiMe camera names to the server's observation keys, `state_key` names the
    state (None to leave it out), `extra` adds constant entries a server's input transform wants.
    The connection opens on the first `infer` (or `connect()`), from the calling thread.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8000, *, api_key: str | None = None,
                 image_keys: Mapping[str, str] = DEFAULT_IMAGE_KEYS, state_key: str | None = DEFAULT_STATE_KEY,
                 prompt_key: str = "prompt", actions_key: str = "actions", image_size: tuple[int, int] | None = (224, 224),
                 extra: Mapping[str, Any] | None = None, connect_attempts: int = 5, backoff_s: float = 0.5,
                 max_backoff_s: float = 5.0, open_timeout_s: float = 10.0, timeout_s: float = 30.0) -> None:
        if connect_attempts < 1:
            raise ValueError("connect_attempts must be >= 1")
        self.uri = host if host.startswith(("ws://", "wss://")) else f"ws://{host}:{port}"
        self._api_key = api_key
        self.image_keys = dict(image_keys)
        self.state_key = state_key
        self.prompt_key = prompt_key
        self.actions_key = actions_key
        self.image_size = image_size
        self.extra = dict(extra or {})
        self.connect_attempts = connect_attempts
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.open_timeout_s = open_timeout_s
        self.timeout_s = timeout_s
        self.metadata: dict[str, Any] = {}
        self.last_timing: dict[str, Any] = {}
        self.connections = 0
        """How many times a connection was opened (1 + reconnects)."""
        self._conn: ClientConnection | None = None

    def __repr__(self) -> str:  # never the API key
        return f"OpenPIPolicy({self.uri!r})"

    # --- connection ----------------------------------------------------------------------------

    def connect(self) -> dict[str, Any]:
        """Open the connection (bounded retries with backoff) and return the server's metadata."""
        if self._conn is not None:
            return self.metadata
        headers = {"Authorization": f"Api-Key {self._api_key}"} if self._api_key else None
        delay = self.backoff_s
        last: Exception | None = None
        for attempt in range(1, self.connect_attempts + 1):
            try:
                conn = connect(self.uri, compression=None, max_size=None, additional_headers=headers,
                               open_timeout=self.open_timeout_s, **_CONNECT_KW)
            except websockets.exceptions.InvalidStatus as e:
                status = e.response.status_code
                if status in (401, 403):
                    raise PolicyError(f"policy server {self.uri} refused the connection ({status}): "
                                      "check the API key") from e
                last = e
            except (OSError, TimeoutError, websockets.exceptions.InvalidHandshake) as e:
                last = e
            else:
                try:
                    self.metadata = self._unpack_reply(conn.recv(timeout=self.timeout_s), what="metadata")
                except (OSError, TimeoutError, websockets.exceptions.ConnectionClosed) as e:
                    conn.close()
                    last = e
                except PolicyError:
                    conn.close()
                    raise
                else:
                    self._conn = conn
                    self.connections += 1
                    log.info("connected to policy server %s (metadata keys %s)", self.uri, sorted(self.metadata))
                    return self.metadata
            if attempt < self.connect_attempts:
                log.warning("policy server %s: attempt %d/%d failed (%s); retrying in %.1fs",
                            self.uri, attempt, self.connect_attempts, last, delay)
                time.sleep(delay)
                delay = min(delay * 2, self.max_backoff_s)
        raise PolicyError(f"policy server {self.uri} unreachable after {self.connect_attempts} attempts: {last}")

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    # --- Policy ----------------------------------------------------------------------------------

    def reset(self) -> None:
        """openpi servers keep no per-episode state: nothing to do."""

    def request(self, obs: Observation, task: str) -> dict[str, Any]:
        """The observation dict sent to the server."""
        out: dict[str, Any] = dict(self.extra)
        for cam, key in self.image_keys.items():
            if cam not in obs.images:
                raise PolicyError(f"observation has no {cam!r} camera (has {sorted(obs.images)})")
            image = np.asarray(obs.images[cam], dtype=np.uint8)
            out[key] = resize_with_pad(image, *self.image_size) if self.image_size else image
        if self.state_key is not None:
            out[self.state_key] = np.asarray(obs.state, dtype=np.float32)
        out[self.prompt_key] = task
        return out

    def infer(self, obs: Observation, task: str) -> np.ndarray:
        """Send one observation, return the server's action chunk (H, 7). Blocking."""
        data = packb(self.request(obs, task))
        reply: bytes | str | None = None
        for attempt in (1, 2):
            conn = self._conn or self._connect_conn()
            try:
                conn.send(data)
                reply = conn.recv(timeout=self.timeout_s)
                break
            except TimeoutError as e:
                self.close()  # a late reply would be read as the next request's answer
                raise PolicyError(f"policy server {self.uri} gave no reply in {self.timeout_s}s") from e
            except (OSError, websockets.exceptions.ConnectionClosed) as e:
                self._conn = None
                if attempt == 2:
                    raise PolicyError(f"policy server {self.uri} dropped the connection twice: {e}") from e
                log.warning("policy server %s dropped the connection (%s); reconnecting", self.uri, e)
        assert reply is not None
        out = self._unpack_reply(reply, what="reply")
        self.last_timing = out.get("server_timing", {}) if isinstance(out.get("server_timing"), dict) else {}
        if self.actions_key not in out:
            raise PolicyError(f"policy server reply has no {self.actions_key!r} (keys {sorted(out)})")
        actions = np.asarray(out[self.actions_key], dtype=np.float64)
        if actions.ndim != 2 or actions.shape[1] != ACTION_DIM:
            raise PolicyError(f"policy server returned actions of shape {actions.shape}, expected (H, {ACTION_DIM})")
        return actions

    def _connect_conn(self) -> ClientConnection:
        self.connect()
        assert self._conn is not None
        return self._conn

    def _unpack_reply(self, reply: bytes | str, *, what: str) -> dict[str, Any]:
        if isinstance(reply, str):  # the server's traceback; it closes the connection next
            self.close()
            lines = [line for line in reply.strip().splitlines() if line.strip()]
            tail = lines[-1] if lines else "(empty)"
            raise PolicyError(f"policy server {self.uri} failed: {tail}")
        try:
            out = unpackb(reply)
        except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as e:
            raise PolicyError(f"policy server {self.uri} sent an undecodable {what}: {e}") from e
        if not isinstance(out, dict):
            raise PolicyError(f"policy server {self.uri} sent a {type(out).__name__} {what}, expected a map")
        return {k.decode() if isinstance(k, bytes) else k: v for k, v in out.items()}
