"""The stand-in VLM as an OpenAI-compatible HTTP server on loopback.

`GET /v1/models`, `POST /v1/chat/completions` (standard body, images as JPEG/PNG data URLs),
answers in the standard `chat.completion` shape with `usage`. It runs on a `ThreadingHTTPServer`
in its own thread (or as its own process: `python -m hime.sim.vlm_server`), never on the
runtime's event loop, so its pixel work cannot stall the control loop's coroutines; it still
shares the GIL in-process, so the per-request work is kept small (cached perception).

The server knows only what requests carry: see `hime.sim.standin.brain`.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from hime.sim.standin.brain import DEFAULT_MISS_RATE, Brain
from hime.sim.standin.eyes import Eyes
from hime.sim.standin.request import BadRequest, ChatRequest, decode_request

logger = logging.getLogger(__name__)

MODELS = ("hime-standin", "gpt-4o", "qwen3-vl-30b-a3b-instruct")
"""Listed by /v1/models; chat accepts any model name (a config written for a real endpoint runs as is)."""
MAX_BODY_BYTES = 64 * 1024 * 1024
TOKENS_PER_IMAGE = 85
"""What OpenAI-style servers count for a low-detail image; the text estimate is ~4 characters a token."""


def estimate_tokens(text: str) -> int:
    return max(1, (len(text) + 3) // 4) if text else 0


def prompt_tokens(req: ChatRequest) -> int:
    return sum(estimate_tokens(t.text) + 4 for t in req.turns) + TOKENS_PER_IMAGE * req.image_count


def completion(req: ChatRequest, reply: str, *, created: int | None = None) -> dict[str, Any]:
    """The chat.completion body; a reply longer than `max_tokens` is cut, as a server would."""
    finish = "stop"
    if req.max_tokens is not None and estimate_tokens(reply) > req.max_tokens:
        reply, finish = reply[: req.max_tokens * 4], "length"
    used = estimate_tokens(reply)
    p = prompt_tokens(req)
    return {
        "id": "chatcmpl-" + hashlib.sha256((req.digest + reply).encode()).hexdigest()[:24],
        "object": "chat.completion",
        "created": int(time.time()) if created is None else created,
        "model": req.model or MODELS[0],
        "choices": [{"index": 0, "message": {"role": "assistant", "content": reply}, "finish_reason": finish}],
        "usage": {"prompt_tokens": p, "completion_tokens": used, "total_tokens": p + used},
    }


def error_body(message: str, *, kind: str = "invalid_request_error", param: str | None = None,
               code: str | None = None) -> dict[str, Any]:
    return {"error": {"message": message, "type": kind, "param": param, "code": code}}


class StandinServer(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], brain: Brain, *, delay_s: float = 0.0) -> None:
        super().__init__(address, _Handler)
        self.brain = brain
        self.delay_s = delay_s
        self.stats: Counter[str] = Counter()
        self._stats_lock = threading.Lock()

    def count(self, key: str) -> None:
        with self._stats_lock:
            self.stats[key] += 1


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server: StandinServer

    def log_message(self, format: str, *args: Any) -> None:
        logger.debug("%s - %s", self.address_string(), format % args)

    def _send(self, status: int, body: dict[str, Any]) -> None:
        data = json.dumps(body).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def _path(self) -> str:
        return self.path.split("?", 1)[0].rstrip("/")

    def do_GET(self) -> None:
        path = self._path()
        if path in ("/v1/models", "/models"):
            now = int(time.time())
            self._send(200, {"object": "list", "data": [
                {"id": m, "object": "model", "created": now, "owned_by": "hime-standin"} for m in MODELS]})
        elif path in ("/health", "/v1/health"):
            self._send(200, {"status": "ok"})
        else:
            self._send(404, error_body(f"no route GET {path}", code="not_found"))

    def do_POST(self) -> None:
        path = self._path()
        length = self.headers.get("Content-Length")
        if length is None or not length.isdigit():
            self.close_connection = True
            self._send(411, error_body("a Content-Length header is required"))
            return
        size = int(length)
        if size > MAX_BODY_BYTES:
            self.close_connection = True
            self._send(413, error_body(f"request body larger than {MAX_BODY_BYTES} bytes"))
            return
        raw = self.rfile.read(size)
        if path not in ("/v1/chat/completions", "/chat/completions"):
            self._send(404, error_body(f"no route POST {path}", code="not_found"))
            return
        try:
            body = json.loads(raw)
        except ValueError as exc:
            self._send(400, error_body(f"the body is not valid JSON: {exc}"))
            return
        try:
            if isinstance(body, dict) and body.get("stream"):
                raise BadRequest("streaming is not supported by the stand-in", "stream")
            if isinstance(body, dict) and body.get("n", 1) != 1:
                raise BadRequest("only n=1 is supported", "n")
            req = decode_request(body)
        except BadRequest as exc:
            self.server.count("bad_request")
            self._send(400, error_body(str(exc), param=exc.param))
            return
        try:
            kind, reply = self.server.brain.respond(req)
        except Exception as exc:  # a bug in the brain must answer 500, not drop the connection
            logger.exception("stand-in brain failed")
            self._send(500, error_body(f"stand-in failure: {type(exc).__name__}: {exc}", kind="server_error"))
            return
        self.server.count(kind)
        if self.server.delay_s:
            time.sleep(self.server.delay_s)
        self._send(HTTPStatus.OK, completion(req, reply))


class StandinHandle:
    """A running stand-in: `.url` is the OpenAI base URL (`http://127.0.0.1:PORT/v1`)."""

    def __init__(self, server: StandinServer, thread: threading.Thread) -> None:
        self._server = server
        self._thread = thread
        host, port = server.server_address[:2]
        self.host = str(host)
        self.port = int(port)
        self.url = f"http://{self.host}:{self.port}/v1"

    @property
    def brain(self) -> Brain:
        return self._server.brain

    @property
    def stats(self) -> Counter[str]:
        """Requests answered, by prompt kind ("sentry", "planner_turn1", ...) and "bad_request"."""
        return Counter(self._server.stats)

    def close(self) -> None:
        if self._thread.is_alive():
            self._server.shutdown()
            self._thread.join(timeout=5)
        self._server.server_close()

    def __enter__(self) -> StandinHandle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_server(host: str = "127.0.0.1", port: int = 0, *, seed: int = 0,
                sentry_miss_rate: float = DEFAULT_MISS_RATE, eyes: Eyes | None = None,
                delay_s: float = 0.0) -> StandinServer:
    brain = Brain(seed=seed, sentry_miss_rate=sentry_miss_rate, eyes=eyes)
    return StandinServer((host, port), brain, delay_s=delay_s)


def start_standin(host: str = "127.0.0.1", port: int = 0, *, seed: int = 0,
                  sentry_miss_rate: float = DEFAULT_MISS_RATE, eyes: Eyes | None = None,
                  delay_s: float = 0.0) -> StandinHandle:
    """Serve the stand-in in a background thread; `port=0` picks a free port. Close the handle when done."""
    server = make_server(host, port, seed=seed, sentry_miss_rate=sentry_miss_rate, eyes=eyes, delay_s=delay_s)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                              name=f"hime-standin:{server.server_address[1]}", daemon=True)
    thread.start()
    return StandinHandle(server, thread)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hime.sim.vlm_server", description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8010)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sentry-miss-rate", type=float, default=DEFAULT_MISS_RATE)
    parser.add_argument("--delay", type=float, default=0.0, help="seconds to wait before each answer")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(asctime)s %(message)s")
    if not 0.0 <= args.sentry_miss_rate <= 1.0:
        parser.error("--sentry-miss-rate must be in [0, 1]")
    try:
        server = make_server(args.host, args.port, seed=args.seed, sentry_miss_rate=args.sentry_miss_rate,
                             delay_s=args.delay)
    except OSError as exc:
        print(f"cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    host, port = server.server_address[:2]
    print(f"hime stand-in VLM serving on http://{host}:{port}/v1 (seed {args.seed})", flush=True)

    def stop(signum: int, frame: object) -> None:
        threading.Thread(target=server.shutdown, daemon=True).start()

    signal.signal(signal.SIGTERM, stop)
    try:
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
