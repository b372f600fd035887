"""One retrying JSON request, shared by the chat client and the embeddings client.

Both talk to OpenAI-compatible servers that fail in the same ways (a vLLM still loading, a proxy
resetting a long request, a rate limit), so the policy lives in one place: bounded retries with
exponential backoff and full jitter on connection errors, timeouts, resets, 408, 429 and 5xx
(honouring Retry-After, capped at 4 x backoff_max_s); no retry on any other 4xx, because asking
again cannot fix a bad request.
Giving up raises the matching `hime.errors` exception naming the URL, never the API key.
"""

from __future__ import annotations

import asyncio
import email.utils
import logging
import random
import re
import socket
import time
from dataclasses import dataclass
from typing import Any

import httpx

from hime.config import EndpointConfig
from hime.errors import EndpointUnreachable, VLMError, VLMHTTPError, VLMResponseError, VLMTimeout

logger = logging.getLogger(__name__)

BODY_EXCERPT_CHARS = 300
_USERINFO_RE = re.compile(r"//[^/@\s]*@")


@dataclass(frozen=True)
class HTTPOutcome:
    """A decoded answer with what it cost: attempts made, the successful attempt's and total time."""

    data: dict[str, Any]
    attempts: int
    latency_s: float
    wall_s: float


def make_http_client(cfg: EndpointConfig) -> httpx.AsyncClient:
    """An AsyncClient with the endpoint's timeouts and headers.

    The connect timeout is short and separate from the read timeout: a dead host should fail in
    seconds, while a Planner turn with eight images may legitimately take a minute.
    """
    timeout = httpx.Timeout(cfg.timeout_s, connect=cfg.connect_timeout_s)
    limits = httpx.Limits(
        max_connections=max(cfg.concurrency, 1) * 2, max_keepalive_connections=cfg.concurrency
    )
    return httpx.AsyncClient(timeout=timeout, limits=limits, headers=auth_headers(cfg))


def auth_headers(cfg: EndpointConfig) -> dict[str, str]:
    """JSON headers plus `Authorization: Bearer <key>` when the environment holds a key."""
    headers = {"Content-Type": "application/json", "Accept": "application/json"}
    key = cfg.api_key()
    if key:
        headers["Authorization"] = f"Bearer {key}"
    return headers


def safe_url(url: str) -> str:
    """The URL without any `user:password@` part, fit for logs and exception messages."""
    return _USERINFO_RE.sub("//", url, count=1)


async def post_json(
    http: httpx.AsyncClient,
    url: str,
    payload: dict[str, Any],
    *,
    cfg: EndpointConfig,
    limiter: asyncio.Semaphore | None = None,
    what: str = "request",
) -> tuple[dict[str, Any], int]:
    """POST `payload` as JSON and return (decoded JSON object, attempts made).

    `limiter` bounds concurrent requests to one endpoint; it is held only while a request is in
    flight, not during backoff sleeps, so a retrying request does not starve the others.
    `what` names the request in logs and errors ("planner request", "embeddings request").
    """
    outcome = await request_json(http, "POST", url, payload, cfg=cfg, limiter=limiter, what=what)
    return outcome.data, outcome.attempts


async def get_json(
    http: httpx.AsyncClient,
    url: str,
    *,
    cfg: EndpointConfig,
    limiter: asyncio.Semaphore | None = None,
    what: str = "request",
) -> tuple[dict[str, Any], int]:
    """GET `url` with the same retry policy as `post_json` (used by the start-up probe)."""
    outcome = await request_json(http, "GET", url, None, cfg=cfg, limiter=limiter, what=what)
    return outcome.data, outcome.attempts


async def request_json(
    http: httpx.AsyncClient,
    method: str,
    url: str,
    payload: dict[str, Any] | None,
    *,
    cfg: EndpointConfig,
    limiter: asyncio.Semaphore | None = None,
    what: str = "request",
) -> HTTPOutcome:
    """The retry loop behind `post_json` / `get_json`, also reporting latency."""
    shown = safe_url(url)
    key = cfg.api_key()
    headers = auth_headers(cfg)
    tries = cfg.max_retries + 1
    start = time.monotonic()
    for attempt in range(1, tries + 1):
        t0 = time.monotonic()
        sent = await _send_once(http, method, url, payload, headers, limiter, cfg=cfg, what=what, shown=shown)
        retry_after: float | None = None
        if isinstance(sent, httpx.Response):
            if 200 <= sent.status_code < 300:
                data = _decode(sent, shown, what)
                return HTTPOutcome(data, attempt, time.monotonic() - t0, time.monotonic() - start)
            failure: VLMError = _http_error(sent, shown, what, key)
            if sent.status_code not in RETRY_STATUSES and sent.status_code < 500:
                failure.attempts = attempt  # requests that reached the endpoint, for API-call counts
                raise failure
            retry_after = _retry_after(sent.headers.get("Retry-After"), cfg.backoff_max_s * 4)
        else:
            failure = sent
        if attempt == tries:
            if tries > 1:
                failure.args = (f"{failure.args[0]} (gave up after {tries} attempts)",)
            failure.attempts = attempt
            raise failure
        delay = retry_after if retry_after is not None else _backoff(cfg, attempt)
        logger.warning("%s; retry %d/%d in %.2f s", failure.args[0], attempt, cfg.max_retries, delay)
        await asyncio.sleep(delay)
    raise AssertionError("unreachable")  # pragma: no cover - the loop always returns or raises


RETRY_STATUSES = frozenset({408, 429})
"""4xx statuses worth retrying (a request timeout, a rate limit); every 5xx is retried too."""

_TIMEOUT_KINDS: tuple[tuple[type[httpx.TimeoutException], str], ...] = (
    (httpx.ConnectTimeout, "connect"),
    (httpx.ReadTimeout, "read"),
    (httpx.WriteTimeout, "write"),
    (httpx.PoolTimeout, "pool"),
)


async def _send_once(
    http: httpx.AsyncClient,
    method: str,
    url: str,
    payload: dict[str, Any] | None,
    headers: dict[str, str],
    limiter: asyncio.Semaphore | None,
    *,
    cfg: EndpointConfig,
    what: str,
    shown: str,
) -> httpx.Response | VLMError:
    """One attempt: the response, or the retryable failure it ended in (an invalid URL raises)."""
    key = cfg.api_key()
    try:
        if limiter is None:
            return await http.request(method, url, json=payload, headers=headers)
        async with limiter:
            return await http.request(method, url, json=payload, headers=headers)
    except (httpx.UnsupportedProtocol, httpx.InvalidURL) as exc:
        reason = f"invalid URL ({_reason(exc, key)})"
        raise EndpointUnreachable(f"{what} to {shown}: {reason}", url=shown, reason=reason) from exc
    except httpx.TimeoutException as exc:
        kind = next((k for cls, k in _TIMEOUT_KINDS if isinstance(exc, cls)), "read")
        limit = cfg.connect_timeout_s if kind == "connect" else cfg.timeout_s
        reason = f"{kind} timeout {limit:g} s"
        return VLMTimeout(f"{what} to {shown} timed out ({reason})", url=shown, reason=reason)
    except httpx.ConnectError as exc:
        reason = _reason(exc, key)
        return EndpointUnreachable(f"cannot reach {shown} ({what}): {reason}", url=shown, reason=reason)
    except httpx.TransportError as exc:  # resets, RemoteProtocolError, ReadError, WriteError
        reason = f"connection failed ({type(exc).__name__}: {_reason(exc, key)})"
        return EndpointUnreachable(f"{what} to {shown}: {reason}", url=shown, reason=reason)


def _http_error(response: httpx.Response, shown: str, what: str, key: str | None) -> VLMHTTPError:
    body = _excerpt(response.text, key)
    status = response.status_code
    return VLMHTTPError(
        f"{what} to {shown} failed: HTTP {status} {response.reason_phrase}: {body}",
        status=status,
        body=body,
        url=shown,
    )


def _backoff(cfg: EndpointConfig, attempt: int) -> float:
    """Full jitter (AWS architecture blog): uniform in [0, min(cap, base * 2^(attempt-1))].

    Jitter spreads the retries of the many concurrent Sentry requests that failed together.
    """
    ceiling = min(cfg.backoff_max_s, cfg.backoff_s * (2 ** (attempt - 1)))
    return random.uniform(0.0, ceiling)


def _retry_after(value: str | None, cap: float) -> float | None:
    """Seconds to wait from a Retry-After header (delta-seconds or HTTP-date), capped; None if absent/bad."""
    if not value:
        return None
    value = value.strip()
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        if when is None:
            return None
        seconds = when.timestamp() - time.time()
    return max(0.0, min(seconds, cap))


def _decode(response: httpx.Response, shown: str, what: str) -> dict[str, Any]:
    try:
        data = response.json()
    except ValueError as exc:
        raise VLMResponseError(
            f"{what} to {shown}: HTTP {response.status_code} but the body is not JSON: "
            f"{_excerpt(response.text, None)}",
            url=shown,
            reason="body is not JSON",
        ) from exc
    if not isinstance(data, dict):
        raise VLMResponseError(
            f"{what} to {shown}: expected a JSON object, got {type(data).__name__}",
            url=shown,
            reason="not a JSON object",
        )
    return data


def _excerpt(text: str, key: str | None) -> str:
    """A short one-line excerpt with any echo of the key masked (some servers quote it back)."""
    text = " ".join(text.split())
    if key:
        text = text.replace(key, "***")
    return text[:BODY_EXCERPT_CHARS] + ("..." if len(text) > BODY_EXCERPT_CHARS else "")


def _reason(exc: BaseException, key: str | None) -> str:
    """The root cause in plain words: httpx says "All connection attempts failed" for a refused port."""
    cause: BaseException | None = exc
    while cause is not None:
        if isinstance(cause, ConnectionRefusedError):
            return "connection refused"
        if isinstance(cause, socket.gaierror):
            return f"cannot resolve host ({cause.strerror or cause})"
        if isinstance(cause, ConnectionResetError):
            return "connection reset by peer"
        cause = cause.__cause__ or cause.__context__
    reason = str(exc) or type(exc).__name__
    if key:
        reason = reason.replace(key, "***")
    return reason
