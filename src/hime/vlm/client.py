"""OpenAI-compatible chat client (vLLM, SGLang, llama.cpp, OpenAI, the stand-in server).

`base_url` follows the OpenAI SDK: the `/v1` root (`http://127.0.0.1:8000/v1`). A bare host
(`http://127.0.0.1:8000`) gets `/v1` appended, because every server above mounts the API there;
a URL pasted with `/chat/completions` on the end is cut back to the root.

Images travel as numpy arrays inside the message parts (`{"type": "image", "image": array}`)
until the last moment; here they become standard `image_url` parts holding JPEG data URLs, with
no extra keys (strict providers reject unknown keys; the prototype added one). JPEG encoding runs
in a worker thread so the control loop on the event loop never waits for Pillow.

An empty reply (`content` null or "") is returned as `text=""`: the HTTP exchange worked, and
whether an empty answer is acceptable is the protocol parser's call (it raises `ProtocolError`).
"""

from __future__ import annotations

import asyncio
import base64
import io
import logging
import statistics
import threading
import time
import weakref
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import httpx
import numpy as np
from PIL import Image

from hime.config import ConfigError, EndpointConfig
from hime.errors import (
    EndpointUnreachable,
    ModelNotServed,
    VLMError,
    VLMHTTPError,
    VLMResponseError,
    VLMTimeout,
)
from hime.schema import ChatResult
from hime.vlm.http import get_json, make_http_client, request_json, safe_url

logger = logging.getLogger(__name__)

JPEG_QUALITY = 90
STATS_KEPT = 10_000


def normalize_base_url(url: str) -> str:
    """The `/v1` root for any of `host`, `host/v1`, `host/v1/`, `host/v1/chat/completions`."""
    raw = url.strip()
    parts = urlsplit(raw)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise ConfigError(f"endpoint URL must be http(s)://host[:port][/v1], got {safe_url(raw)!r}")
    path = parts.path.rstrip("/")
    for suffix in ("/chat/completions", "/completions", "/embeddings", "/models"):
        if path.endswith(suffix):
            path = path[: -len(suffix)]
            break
    if not path:
        path = "/v1"
    return urlunsplit((parts.scheme, parts.netloc, path, "", ""))


@dataclass(frozen=True)
class RequestStat:
    """One chat request as the trace records it (never the prompt, never the key)."""

    role: str
    ok: bool
    latency_s: float
    wall_s: float
    attempts: int
    prompt_tokens: int = 0
    completion_tokens: int = 0
    images: int = 0
    error: str = ""


def encode_jpeg(image: np.ndarray, quality: int = JPEG_QUALITY) -> str:
    """An HxWx3 (or HxW) uint8 array as a `data:image/jpeg;base64,...` URL."""
    array = np.asarray(image)
    if (
        array.dtype != np.uint8
        or array.ndim not in (2, 3)
        or (array.ndim == 3 and array.shape[2] not in (1, 3))
    ):
        raise ValueError(
            f"image parts must be HxWx3 uint8 arrays, got shape {array.shape} dtype {array.dtype}"
        )
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[:, :, 0]
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(array)).save(buf, format="JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


class _JpegCache:
    """Recently encoded arrays, by identity: turn 2 resends turn 1's frames, so each is encoded once.

    Keyed by `id()` and checked through a weak reference, so a recycled id never returns a stale
    encoding; frames are never mutated after they enter working memory.
    """

    def __init__(self, size: int = 64) -> None:
        self.size = size
        self._items: dict[tuple[int, int], tuple[weakref.ref[np.ndarray], str]] = {}
        self._lock = threading.Lock()

    def encode(self, image: np.ndarray, quality: int) -> str:
        key = (id(image), quality)
        with self._lock:
            hit = self._items.get(key)
            if hit is not None and hit[0]() is image:
                return hit[1]
        url = encode_jpeg(image, quality)
        try:
            ref = weakref.ref(image)
        except TypeError:  # not weak-referenceable (e.g. a list): do not cache
            return url
        with self._lock:
            self._items[key] = (ref, url)
            while len(self._items) > self.size:
                self._items.pop(next(iter(self._items)))
        return url


_JPEGS = _JpegCache()


def _encode_messages(messages: list[dict[str, Any]], quality: int) -> tuple[list[dict[str, Any]], int]:
    """Messages with every array image part replaced by a standard image_url part; and the image count."""
    out: list[dict[str, Any]] = []
    images = 0
    for message in messages:
        content = message.get("content")
        if not isinstance(content, list):
            out.append(message)
            continue
        parts: list[Any] = []
        for part in content:
            if isinstance(part, dict) and part.get("type") == "image":
                url = _JPEGS.encode(part["image"], quality)
                parts.append({"type": "image_url", "image_url": {"url": url}})
                images += 1
            else:
                if isinstance(part, dict) and part.get("type") == "image_url":
                    images += 1
                parts.append(part)
        out.append({**message, "content": parts})
    return out, images


def _message_text(data: dict[str, Any], shown: str) -> tuple[str, str]:
    """(content, finish_reason) of the first choice; a reply without one is not an OpenAI reply."""
    choices = data.get("choices")
    if not isinstance(choices, list) or not choices or not isinstance(choices[0], dict):
        error = data.get("error")
        detail = f": server error {error!r}"[:300] if error else ""
        raise VLMResponseError(f"chat reply from {shown} has no choices{detail}")
    choice = choices[0]
    message = choice.get("message")
    if not isinstance(message, dict):
        raise VLMResponseError(f"chat reply from {shown} has no message in choices[0]")
    content = message.get("content")
    if isinstance(content, list):  # some servers answer with content parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    if content is not None and not isinstance(content, str):
        raise VLMResponseError(f"chat reply from {shown}: content is {type(content).__name__}, not text")
    return content or "", str(choice.get("finish_reason") or "")


def _int(value: Any) -> int:
    try:
        return int(value)
    except (TypeError, ValueError):
        return 0


class OpenAIClient:
    """A `protocols.VLMClient` for one endpoint, with its own concurrency limit and request stats.

    `name` ("planner", "sentry") appears in errors and logs so a user knows which flag to fix.
    Pass `http` to share a connection pool; the client then does not close it.
    """

    def __init__(
        self,
        cfg: EndpointConfig,
        *,
        name: str = "vlm",
        http: httpx.AsyncClient | None = None,
        jpeg_quality: int = JPEG_QUALITY,
    ) -> None:
        if cfg.url is None:
            raise ConfigError(
                f"{name} endpoint has no url (url=None means the built-in stand-in server: start it "
                "and pass its URL)"
            )
        self.cfg = cfg
        self.name = name
        self.base_url = normalize_base_url(cfg.url)
        self.jpeg_quality = jpeg_quality
        self._http = http if http is not None else make_http_client(cfg)
        self._owns_http = http is None
        self._limiter = asyncio.Semaphore(cfg.concurrency)
        self.stats: deque[RequestStat] = deque(maxlen=STATS_KEPT)

    @property
    def model(self) -> str:
        return self.cfg.model

    async def chat(
        self, messages: list[dict[str, Any]], *, max_tokens: int | None = None, role: str = ""
    ) -> ChatResult:
        """POST /chat/completions; raises a `hime.errors.VLMError` subclass when no answer came."""
        role = role or self.name
        start = time.monotonic()
        images = 0
        try:
            encoded, images = await asyncio.to_thread(_encode_messages, messages, self.jpeg_quality)
            payload = {
                "model": self.cfg.model,
                "messages": encoded,
                "temperature": self.cfg.temperature,
                "max_tokens": max_tokens or self.cfg.max_tokens,
            }
            outcome = await request_json(
                self._http,
                "POST",
                f"{self.base_url}/chat/completions",
                payload,
                cfg=self.cfg,
                limiter=self._limiter,
                what=f"{role} request",
            )
            text, finish = _message_text(outcome.data, safe_url(self.base_url))
        except VLMError as exc:
            self._record(
                role, False, 0.0, time.monotonic() - start, 0, images=images, error=type(exc).__name__
            )
            raise
        usage = outcome.data.get("usage") if isinstance(outcome.data.get("usage"), dict) else {}
        result = ChatResult(
            text=text,
            model=str(outcome.data.get("model") or self.cfg.model),
            prompt_tokens=_int(usage.get("prompt_tokens")),
            completion_tokens=_int(usage.get("completion_tokens")),
            latency_s=outcome.latency_s,
            attempts=outcome.attempts,
            images=images,
            wall_s=time.monotonic() - start,
            finish_reason=finish,
        )
        self._record(
            role,
            True,
            result.latency_s,
            result.wall_s,
            result.attempts,
            prompt_tokens=result.prompt_tokens,
            completion_tokens=result.completion_tokens,
            images=images,
        )
        return result

    def _record(self, role: str, ok: bool, latency: float, wall: float, attempts: int, **extra: Any) -> None:
        self.stats.append(
            RequestStat(role=role, ok=ok, latency_s=latency, wall_s=wall, attempts=attempts, **extra)
        )

    def stats_summary(self) -> dict[str, Any]:
        """Counts, token totals and latency percentiles of the requests so far (for the trace/summary)."""
        ok = [s for s in self.stats if s.ok]
        latencies = sorted(s.latency_s for s in ok)
        summary: dict[str, Any] = {
            "endpoint": safe_url(self.base_url),
            "model": self.cfg.model,
            "requests": len(self.stats),
            "failures": len(self.stats) - len(ok),
            "retries": sum(max(s.attempts - 1, 0) for s in ok),
            "prompt_tokens": sum(s.prompt_tokens for s in ok),
            "completion_tokens": sum(s.completion_tokens for s in ok),
            "images": sum(s.images for s in ok),
            "latency_p50_s": statistics.median(latencies) if latencies else None,
            "latency_p95_s": latencies[min(len(latencies) - 1, int(0.95 * len(latencies)))]
            if latencies
            else None,
        }
        return summary

    def stats_rows(self) -> list[dict[str, Any]]:
        return [asdict(s) for s in self.stats]

    async def probe(self) -> list[str]:
        """GET /models once at start: fail early, with the fix in the message, instead of mid-episode.

        Returns the served model ids. A server without a /models route (404/405) is tolerated with a
        warning: serving chat is what matters, and the first chat call will tell.
        """
        shown = safe_url(self.base_url)
        flag = f"--{self.name}-url" if self.name in ("planner", "sentry", "embed") else "the endpoint URL"
        try:
            data, _ = await get_json(
                self._http,
                f"{self.base_url}/models",
                cfg=self.cfg,
                limiter=self._limiter,
                what=f"{self.name} probe",
            )
        except (EndpointUnreachable, VLMTimeout) as exc:
            raise EndpointUnreachable(
                f"cannot reach {self.name} endpoint {shown}: {exc.reason}; start the server (e.g. vLLM) "
                f"or pass {flag}",
                url=exc.url,
                reason=exc.reason,
            ) from exc
        except VLMHTTPError as exc:
            if exc.status in (404, 405):
                logger.warning(
                    "%s endpoint %s has no /models route; skipping the model check", self.name, shown
                )
                return []
            raise
        entries = data.get("data")
        if not isinstance(entries, list):
            raise VLMResponseError(f"{self.name} endpoint {shown}: /models reply has no 'data' list")
        served = [str(e.get("id")) for e in entries if isinstance(e, dict) and e.get("id") is not None]
        if self.cfg.model not in served:
            listed = ", ".join(served) or "(none)"
            raise ModelNotServed(
                f"{self.name} endpoint {shown} does not serve model {self.cfg.model!r}; it serves: {listed}"
            )
        return served

    async def aclose(self) -> None:
        if self._owns_http:
            await self._http.aclose()

    async def __aenter__(self) -> OpenAIClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()
