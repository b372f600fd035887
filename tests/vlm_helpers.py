"""A scripted OpenAI-compatible HTTP server on 127.0.0.1 for tests (a real server, real sockets).

Tests enqueue what the server answers (status, headers, body, delay, or a connection reset) and
read back what it received. Reusable by any area that talks to an OpenAI-compatible endpoint:

    with ScriptedOpenAIServer(models=["m"]) as srv:
        srv.enqueue_chat("<status>done</status>")
        srv.enqueue(status=503, headers={"Retry-After": "0"})
        cfg = EndpointConfig(url=srv.url, model="m")
        ...
        assert srv.requests[0].json["temperature"] == 0.6

Requests not covered by the queue go to `responder` (a callable taking the `RecordedRequest`
and returning a `Scripted`), then to the built-in `GET /v1/models`; anything else gets a 500
"unscripted request", so a test that forgot a reply fails loudly instead of hanging.
"""

from __future__ import annotations

import contextlib
import json
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


@dataclass
class Scripted:
    """One scripted answer. `reset=True` closes the socket with an RST instead of answering."""

    status: int = 200
    body: bytes | str | dict[str, Any] | list[Any] = b""
    headers: dict[str, str] = field(default_factory=dict)
    delay: float = 0.0
    reset: bool = False
    path: str | None = None
    """Only answer a request to this path (e.g. "/v1/embeddings"); None answers any path."""


@dataclass
class RecordedRequest:
    method: str
    path: str
    headers: dict[str, str]
    body: bytes
    started: float
    ended: float = 0.0

    @property
    def json(self) -> Any:
        return json.loads(self.body) if self.body else None


def chat_completion(
    text: str | None,
    *,
    model: str = "test-model",
    prompt_tokens: int = 11,
    completion_tokens: int = 7,
    finish_reason: str = "stop",
) -> dict[str, Any]:
    """The body of a `/chat/completions` answer as OpenAI and vLLM send it."""
    return {
        "id": "chatcmpl-test",
        "object": "chat.completion",
        "created": int(time.time()),
        "model": model,
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": text},
                "finish_reason": finish_reason,
            }
        ],
        "usage": {
            "prompt_tokens": prompt_tokens,
            "completion_tokens": completion_tokens,
            "total_tokens": prompt_tokens + completion_tokens,
        },
    }


class ScriptedOpenAIServer:
    """ThreadingHTTPServer on a free loopback port; `url` is the `/v1` root."""

    def __init__(
        self,
        *,
        models: list[str] | None = None,
        responder: Callable[[RecordedRequest], Scripted] | None = None,
    ) -> None:
        self.models = list(models) if models is not None else ["test-model"]
        self.responder = responder
        self.requests: list[RecordedRequest] = []
        self.max_concurrent = 0
        self._active = 0
        self._queue: deque[Scripted] = deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._httpd = _Server(("127.0.0.1", 0), _Handler)
        self._httpd.owner = self
        self._thread: threading.Thread | None = None

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    def start(self) -> ScriptedOpenAIServer:
        self._thread = threading.Thread(
            target=self._httpd.serve_forever,
            kwargs={"poll_interval": 0.02},
            name="scripted-openai",
            daemon=True,
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()  # wakes handlers sleeping in a scripted delay
        self._httpd.shutdown()
        self._httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> ScriptedOpenAIServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- scripting -------------------------------------------------------------------------
    def enqueue(
        self,
        body: bytes | str | dict[str, Any] | list[Any] = b"",
        *,
        status: int = 200,
        headers: dict[str, str] | None = None,
        delay: float = 0.0,
        reset: bool = False,
        path: str | None = None,
        times: int = 1,
    ) -> None:
        for _ in range(times):
            item = Scripted(status, body, dict(headers or {}), delay, reset, path)
            with self._lock:
                self._queue.append(item)

    def enqueue_chat(self, text: str | None, *, delay: float = 0.0, times: int = 1, **kwargs: Any) -> None:
        """A successful chat completion whose content is `text`."""
        self.enqueue(chat_completion(text, **kwargs), delay=delay, times=times, path="/v1/chat/completions")

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._queue)

    def chat_requests(self) -> list[RecordedRequest]:
        with self._lock:
            return [r for r in self.requests if r.path.endswith("/chat/completions")]

    # -- serving (handler threads) ---------------------------------------------------------
    def _next(self, request: RecordedRequest) -> Scripted:
        with self._lock:
            for i, item in enumerate(self._queue):
                if item.path is None or item.path == request.path:
                    del self._queue[i]
                    return item
        if self.responder is not None:
            return self.responder(request)
        if request.method == "GET" and request.path.rstrip("/") == "/v1/models":
            data = [{"id": m, "object": "model", "owned_by": "test"} for m in self.models]
            return Scripted(body={"object": "list", "data": data})
        return Scripted(status=500, body={"error": {"message": f"unscripted request {request.path}"}})

    def _enter(self, request: RecordedRequest) -> None:
        with self._lock:
            self.requests.append(request)
            self._active += 1
            self.max_concurrent = max(self.max_concurrent, self._active)

    def _leave(self, request: RecordedRequest) -> None:
        with self._lock:
            self._active -= 1
            request.ended = time.monotonic()


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    block_on_close = False
    owner: ScriptedOpenAIServer

    def handle_error(self, request: Any, client_address: Any) -> None:
        """Clients that time out and hang up are part of the script; stay quiet about them."""


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:
        pass

    def do_GET(self) -> None:
        self._serve()

    def do_POST(self) -> None:
        self._serve()

    def _serve(self) -> None:
        owner = self.server.owner
        length = int(self.headers.get("Content-Length") or 0)
        body = self.rfile.read(length) if length else b""
        request = RecordedRequest(
            method=self.command,
            path=self.path.split("?", 1)[0],
            headers={k.lower(): v for k, v in self.headers.items()},
            body=body,
            started=time.monotonic(),
        )
        owner._enter(request)
        try:
            script = owner._next(request)
            if script.delay:
                owner._stop.wait(script.delay)
            if script.reset:
                self._reset()
                return
            self._answer(script)
        finally:
            owner._leave(request)

    def _answer(self, script: Scripted) -> None:
        body = script.body
        content_type = "application/json"
        if isinstance(body, dict | list):
            payload = json.dumps(body).encode()
        elif isinstance(body, str):
            payload = body.encode()
            content_type = "text/plain; charset=utf-8"
        else:
            payload = body
        with contextlib.suppress(OSError):
            self.send_response(script.status)
            headers = {"Content-Type": content_type, **script.headers}
            for name, value in headers.items():
                self.send_header(name, value)
            self.send_header("Content-Length", str(len(payload)))
            self.end_headers()
            self.wfile.write(payload)
            self.wfile.flush()

    def _reset(self) -> None:
        """Abort the connection with an RST (SO_LINGER 0), as a crashing proxy or server would."""
        self.close_connection = True
        with contextlib.suppress(OSError):
            self.connection.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            self.connection.close()


def free_port() -> int:
    """A loopback port nobody listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
