"""OpenAIClient and post_json against a real HTTP server on 127.0.0.1 (tests/vlm_helpers.py)."""

from __future__ import annotations

import asyncio
import base64
import email.utils
import io
import logging
import pickle
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from PIL import Image

from hime.config import ConfigError, EndpointConfig
from hime.errors import (
    EndpointUnreachable,
    HimeError,
    ModelNotServed,
    VLMHTTPError,
    VLMResponseError,
    VLMTimeout,
)
from hime.vlm import OpenAIClient, make_http_client, normalize_base_url, post_json
from hime.vlm.http import _retry_after
from vlm_helpers import ScriptedOpenAIServer, free_port

KEY = "sk-test-NEVER-LOG-THIS-0123456789"
KEY_ENV = "HIME_TEST_VLM_KEY"


@pytest.fixture
def server() -> Iterator[ScriptedOpenAIServer]:
    with ScriptedOpenAIServer(models=["test-model", "other-model"]) as srv:
        yield srv


@pytest.fixture(autouse=True)
def api_key(monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv(KEY_ENV, KEY)
    return KEY


def make_cfg(url: str, **overrides: Any) -> EndpointConfig:
    fields: dict[str, Any] = {
        "url": url,
        "model": "test-model",
        "api_key_env": (KEY_ENV,),
        "backoff_s": 0.01,
        "backoff_max_s": 0.05,
        "max_retries": 2,
        "timeout_s": 5.0,
        "connect_timeout_s": 1.0,
    }
    fields.update(overrides)
    return EndpointConfig(**fields)


def gradient_image(h: int = 32, w: int = 48) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([x * 255 // w, y * 255 // h, np.full_like(x, 128)], axis=-1).astype(np.uint8)


def user_message(text: str, *images: np.ndarray) -> list[dict[str, Any]]:
    parts: list[dict[str, Any]] = [{"type": "text", "text": text}]
    parts += [{"type": "image", "image": im} for im in images]
    return [{"role": "system", "content": "You are the PLANNER."}, {"role": "user", "content": parts}]


# --------------------------------------------------------------------------------------------
# success path


async def test_chat_success_sends_standard_parts_and_reports_usage(server: ScriptedOpenAIServer) -> None:
    server.enqueue_chat("<status>done</status>", prompt_tokens=321, completion_tokens=9)
    image = gradient_image()
    async with OpenAIClient(make_cfg(server.url), name="sentry") as client:
        result = await client.chat(user_message("judge", image, image), max_tokens=77)

    assert result.text == "<status>done</status>"
    assert (result.prompt_tokens, result.completion_tokens) == (321, 9)
    assert result.images == 2 and result.attempts == 1 and result.finish_reason == "stop"
    assert result.model == "test-model"
    assert 0 < result.latency_s <= result.wall_s

    (req,) = server.chat_requests()
    assert req.method == "POST" and req.path == "/v1/chat/completions"
    assert req.headers["authorization"] == f"Bearer {KEY}"
    payload = req.json
    assert payload["model"] == "test-model"
    assert payload["temperature"] == 0.6
    assert payload["max_tokens"] == 77
    assert payload["messages"][0] == {"role": "system", "content": "You are the PLANNER."}
    parts = payload["messages"][1]["content"]
    assert parts[0] == {"type": "text", "text": "judge"}
    for part in parts[1:]:
        assert set(part) == {"type", "image_url"} and part["type"] == "image_url"
        assert set(part["image_url"]) == {"url"}
        url = part["image_url"]["url"]
        assert url.startswith("data:image/jpeg;base64,")
        decoded = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
        assert decoded.shape == image.shape
        assert np.abs(decoded.astype(int) - image.astype(int)).mean() < 4  # quality ~90 JPEG


async def test_default_max_tokens_and_plain_string_content(server: ScriptedOpenAIServer) -> None:
    server.enqueue_chat("hello")
    async with OpenAIClient(make_cfg(server.url, max_tokens=123, temperature=0.0)) as client:
        result = await client.chat([{"role": "user", "content": "hi"}])
    assert result.images == 0
    payload = server.chat_requests()[0].json
    assert payload["max_tokens"] == 123 and payload["temperature"] == 0.0
    assert payload["messages"] == [{"role": "user", "content": "hi"}]


async def test_empty_or_null_content_is_empty_text(server: ScriptedOpenAIServer) -> None:
    server.enqueue_chat(None, finish_reason="length")
    server.enqueue_chat("")
    async with OpenAIClient(make_cfg(server.url)) as client:
        first = await client.chat([{"role": "user", "content": "x"}])
        second = await client.chat([{"role": "user", "content": "x"}])
    assert first.text == "" and first.finish_reason == "length"
    assert second.text == ""


async def test_missing_usage_counts_zero(server: ScriptedOpenAIServer) -> None:
    server.enqueue({"choices": [{"message": {"content": "ok"}}]}, path="/v1/chat/completions")
    async with OpenAIClient(make_cfg(server.url)) as client:
        result = await client.chat([{"role": "user", "content": "x"}])
    assert (result.text, result.prompt_tokens, result.completion_tokens) == ("ok", 0, 0)


async def test_bad_image_part_is_a_clear_error(server: ScriptedOpenAIServer) -> None:
    async with OpenAIClient(make_cfg(server.url)) as client:
        with pytest.raises(ValueError, match="uint8"):
            await client.chat(user_message("x", np.zeros((8, 8, 3), dtype=np.float32)))
    assert server.requests == []


# --------------------------------------------------------------------------------------------
# retries


async def test_retries_503_then_succeeds(
    server: ScriptedOpenAIServer, caplog: pytest.LogCaptureFixture
) -> None:
    server.enqueue({"error": "loading"}, status=503, times=2)
    server.enqueue_chat("finally")
    caplog.set_level(logging.WARNING, logger="hime.vlm.http")
    async with OpenAIClient(make_cfg(server.url), name="planner") as client:
        result = await client.chat([{"role": "user", "content": "x"}])
    assert result.text == "finally" and result.attempts == 3
    assert len(server.chat_requests()) == 3
    retries = [r for r in caplog.records if r.name == "hime.vlm.http"]
    assert len(retries) == 2 and all(r.levelno == logging.WARNING for r in retries)
    assert "503" in retries[0].getMessage() and server.url in retries[0].getMessage()
    assert client.stats_summary()["retries"] == 2


async def test_429_honours_retry_after_seconds(server: ScriptedOpenAIServer) -> None:
    server.enqueue({"error": "slow down"}, status=429, headers={"Retry-After": "0.4"})
    server.enqueue_chat("ok")
    # backoff alone would wait at most 0.05 s; the header asks for 0.4 s (cap 4 * backoff_max_s = 0.8 s)
    async with OpenAIClient(make_cfg(server.url, backoff_max_s=0.2)) as client:
        t0 = time.monotonic()
        result = await client.chat([{"role": "user", "content": "x"}])
        elapsed = time.monotonic() - t0
    assert result.attempts == 2
    first, second = server.chat_requests()
    assert second.started - first.started >= 0.35
    assert elapsed >= 0.35


async def test_429_retry_after_is_capped(server: ScriptedOpenAIServer) -> None:
    server.enqueue(status=429, headers={"Retry-After": "3600"})
    server.enqueue_chat("ok")
    async with OpenAIClient(make_cfg(server.url, backoff_max_s=0.02)) as client:
        result = await client.chat([{"role": "user", "content": "x"}])
    first, second = server.chat_requests()
    assert result.text == "ok"
    assert second.started - first.started < 2.0  # capped at 4 * 0.02 s, not an hour


async def test_408_and_503_retry_after_are_retried(server: ScriptedOpenAIServer) -> None:
    server.enqueue(status=408)
    server.enqueue(status=503, headers={"Retry-After": "0.3"})
    server.enqueue_chat("ok")
    async with OpenAIClient(make_cfg(server.url, backoff_max_s=0.1)) as client:
        result = await client.chat([{"role": "user", "content": "x"}])
    assert result.attempts == 3
    _, second, third = server.chat_requests()
    assert third.started - second.started >= 0.25


def test_errors_pickle_with_their_attributes() -> None:
    error = VLMHTTPError("planner request failed", status=503, body="busy", url="http://h/v1")
    copy = pickle.loads(pickle.dumps(error))
    assert (type(copy), str(copy), copy.status, copy.body, copy.url) == (
        VLMHTTPError,
        "planner request failed",
        503,
        "busy",
        "http://h/v1",
    )
    timeout = pickle.loads(pickle.dumps(VLMTimeout("t", url="u", reason="read timeout 1 s")))
    assert timeout.reason == "read timeout 1 s"


def test_retry_after_parsing() -> None:
    assert _retry_after("2", 10) == 2.0
    assert _retry_after(" 1.5 ", 10) == 1.5
    assert _retry_after("100", 10) == 10
    assert _retry_after("-5", 10) == 0.0
    assert _retry_after(None, 10) is None
    assert _retry_after("soon", 10) is None
    future = email.utils.formatdate(time.time() + 5, usegmt=True)
    assert 3.0 <= (_retry_after(future, 10) or 0) <= 5.0
    past = email.utils.formatdate(time.time() - 60, usegmt=True)
    assert _retry_after(past, 10) == 0.0


async def test_gives_up_after_max_retries_on_503(server: ScriptedOpenAIServer) -> None:
    server.enqueue("overloaded", status=503, times=5)
    async with OpenAIClient(make_cfg(server.url, max_retries=2), name="planner") as client:
        with pytest.raises(VLMHTTPError) as info:
            await client.chat([{"role": "user", "content": "x"}])
        assert client.stats_summary()["failures"] == 1
    assert info.value.status == 503
    assert "overloaded" in info.value.body
    assert "gave up after 3 attempts" in str(info.value)
    assert server.url in str(info.value)
    assert len(server.chat_requests()) == 3
    assert server.pending == 2


async def test_no_retry_on_400(server: ScriptedOpenAIServer) -> None:
    server.enqueue({"error": {"message": "image_url: unknown key 'meta'"}}, status=400, times=3)
    async with OpenAIClient(make_cfg(server.url)) as client:
        with pytest.raises(VLMHTTPError) as info:
            await client.chat([{"role": "user", "content": "x"}])
    assert info.value.status == 400
    assert "unknown key" in info.value.body and "unknown key" in str(info.value)
    assert len(server.chat_requests()) == 1


async def test_timeouts_retried_then_give_up(server: ScriptedOpenAIServer) -> None:
    server.enqueue_chat("too late", delay=2.0, times=2)
    async with OpenAIClient(make_cfg(server.url, timeout_s=0.2, max_retries=1)) as client:
        with pytest.raises(VLMTimeout) as info:
            await client.chat([{"role": "user", "content": "x"}])
    assert "read timeout 0.2 s" in str(info.value)
    assert len(server.chat_requests()) == 2


async def test_timeout_then_success(server: ScriptedOpenAIServer) -> None:
    server.enqueue_chat("too late", delay=2.0)
    server.enqueue_chat("in time")
    async with OpenAIClient(make_cfg(server.url, timeout_s=0.3)) as client:
        result = await client.chat([{"role": "user", "content": "x"}])
    assert result.text == "in time" and result.attempts == 2
    assert result.latency_s < result.wall_s


async def test_connection_reset_retried_then_success(server: ScriptedOpenAIServer) -> None:
    server.enqueue(reset=True)
    server.enqueue_chat("after reset")
    async with OpenAIClient(make_cfg(server.url)) as client:
        result = await client.chat([{"role": "user", "content": "x"}])
    assert result.text == "after reset" and result.attempts == 2


async def test_connection_resets_give_up(server: ScriptedOpenAIServer) -> None:
    server.enqueue(reset=True, times=3)
    async with OpenAIClient(make_cfg(server.url, max_retries=2)) as client:
        with pytest.raises(EndpointUnreachable) as info:
            await client.chat([{"role": "user", "content": "x"}])
    assert "gave up after 3 attempts" in str(info.value)
    assert len(server.chat_requests()) == 3


async def test_refused_port_chat_raises_unreachable() -> None:
    url = f"http://127.0.0.1:{free_port()}/v1"
    async with OpenAIClient(make_cfg(url, max_retries=1)) as client:
        with pytest.raises(EndpointUnreachable, match="connection refused"):
            await client.chat([{"role": "user", "content": "x"}])


async def test_non_json_and_choiceless_replies(server: ScriptedOpenAIServer) -> None:
    server.enqueue(b"<html>gateway</html>", headers={"Content-Type": "text/html"})
    server.enqueue({"object": "chat.completion", "choices": []})
    server.enqueue({"error": {"message": "context too long"}})
    async with OpenAIClient(make_cfg(server.url)) as client:
        with pytest.raises(VLMResponseError, match="not JSON"):
            await client.chat([{"role": "user", "content": "x"}])
        with pytest.raises(VLMResponseError, match="no choices"):
            await client.chat([{"role": "user", "content": "x"}])
        with pytest.raises(VLMResponseError, match="context too long"):
            await client.chat([{"role": "user", "content": "x"}])
    assert len(server.chat_requests()) == 3  # malformed 2xx answers are not retried


# --------------------------------------------------------------------------------------------
# probe


async def test_probe_lists_models(server: ScriptedOpenAIServer) -> None:
    async with OpenAIClient(make_cfg(server.url)) as client:
        assert await client.probe() == ["test-model", "other-model"]
    (req,) = server.requests
    assert (req.method, req.path) == ("GET", "/v1/models")
    assert req.headers["authorization"] == f"Bearer {KEY}"


async def test_probe_refused_port_names_the_fix() -> None:
    url = f"http://127.0.0.1:{free_port()}/v1"
    async with OpenAIClient(make_cfg(url, max_retries=0), name="planner") as client:
        with pytest.raises(EndpointUnreachable) as info:
            await client.probe()
    message = str(info.value)
    assert "cannot reach planner endpoint" in message and url in message
    assert "connection refused" in message and "--planner-url" in message
    assert info.value.url.startswith(url)


async def test_probe_model_not_served(server: ScriptedOpenAIServer) -> None:
    async with OpenAIClient(make_cfg(server.url, model="qwen-vl-72b"), name="sentry") as client:
        with pytest.raises(ModelNotServed) as info:
            await client.probe()
    assert "'qwen-vl-72b'" in str(info.value) and "test-model, other-model" in str(info.value)
    assert isinstance(info.value, HimeError)


async def test_probe_tolerates_missing_models_route(
    server: ScriptedOpenAIServer, caplog: pytest.LogCaptureFixture
) -> None:
    server.enqueue({"detail": "Not Found"}, status=404, path="/v1/models")
    async with OpenAIClient(make_cfg(server.url)) as client:
        assert await client.probe() == []
    assert any("no /models route" in r.getMessage() for r in caplog.records)


# --------------------------------------------------------------------------------------------
# concurrency, secrets, URLs


async def test_concurrency_limit_is_respected(server: ScriptedOpenAIServer) -> None:
    server.enqueue_chat("ok", delay=0.15, times=6)
    async with OpenAIClient(make_cfg(server.url, concurrency=2)) as client:
        results = await asyncio.gather(
            *(client.chat([{"role": "user", "content": str(i)}]) for i in range(6))
        )
        assert len(client.stats) == 6
    assert [r.text for r in results] == ["ok"] * 6
    assert server.max_concurrent == 2


async def test_api_key_never_in_errors_or_logs(
    server: ScriptedOpenAIServer, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    # a server that echoes the key back in its error body (some gateways do)
    server.enqueue({"error": f"invalid key {KEY}"}, status=500, times=2)
    server.enqueue({"error": f"bad request for key {KEY}"}, status=401)
    async with OpenAIClient(make_cfg(server.url, max_retries=1)) as client:
        with pytest.raises(VLMHTTPError) as first:
            await client.chat([{"role": "user", "content": "x"}])
        with pytest.raises(VLMHTTPError) as second:
            await client.chat([{"role": "user", "content": "x"}])
        rows = client.stats_rows()
    for exc in (first.value, second.value):
        assert KEY not in str(exc) and KEY not in exc.body and KEY not in repr(exc.args)
        assert "***" in exc.body
    assert caplog.records, "expected retry warnings"
    for record in caplog.records:
        assert KEY not in record.getMessage()
    assert KEY not in repr(rows)
    assert all(r.headers["authorization"] == f"Bearer {KEY}" for r in server.chat_requests())


async def test_no_key_no_auth_header(server: ScriptedOpenAIServer, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(KEY_ENV)
    server.enqueue_chat("ok")
    async with OpenAIClient(make_cfg(server.url)) as client:
        await client.chat([{"role": "user", "content": "x"}])
    assert "authorization" not in server.chat_requests()[0].headers


@pytest.mark.parametrize(
    ("given", "expected"),
    [
        ("http://127.0.0.1:8000/v1", "http://127.0.0.1:8000/v1"),
        ("http://127.0.0.1:8000/v1/", "http://127.0.0.1:8000/v1"),
        ("http://127.0.0.1:8000", "http://127.0.0.1:8000/v1"),
        ("http://127.0.0.1:8000/", "http://127.0.0.1:8000/v1"),
        ("http://127.0.0.1:8000/v1/chat/completions", "http://127.0.0.1:8000/v1"),
        ("https://api.example.com/openai/v1", "https://api.example.com/openai/v1"),
    ],
)
def test_normalize_base_url(given: str, expected: str) -> None:
    assert normalize_base_url(given) == expected


def test_bad_urls_are_config_errors() -> None:
    with pytest.raises(ConfigError):
        normalize_base_url("127.0.0.1:8000")
    with pytest.raises(ConfigError, match="stand-in"):
        OpenAIClient(EndpointConfig(url=None))


async def test_post_json_shared_helper(server: ScriptedOpenAIServer) -> None:
    """The function the embeddings client uses: same retry policy, any JSON payload."""
    embedding = {"object": "list", "data": [{"index": 0, "embedding": [0.1, 0.2]}]}
    server.enqueue(status=502, path="/v1/embeddings")
    server.enqueue(embedding, path="/v1/embeddings")
    cfg = make_cfg(server.url)
    limiter = asyncio.Semaphore(1)
    async with make_http_client(cfg) as http:
        data, attempts = await post_json(
            http,
            f"{server.url}/embeddings",
            {"model": "e", "input": ["a"]},
            cfg=cfg,
            limiter=limiter,
            what="embeddings request",
        )
    assert data == embedding and attempts == 2
    assert server.requests[-1].json == {"model": "e", "input": ["a"]}
    assert server.requests[-1].headers["authorization"] == f"Bearer {KEY}"


def test_jpeg_cache_reuses_an_encoding_and_never_a_stale_one() -> None:
    import gc

    import numpy as np

    from hime.vlm import client as client_mod

    cache = client_mod._JpegCache(size=4)
    a = np.zeros((8, 8, 3), np.uint8)
    first = cache.encode(a, client_mod.JPEG_QUALITY)
    assert cache.encode(a, client_mod.JPEG_QUALITY) is first  # the same string object: not re-encoded
    assert cache.encode(a, 30) == client_mod.encode_jpeg(a, 30) != first  # another quality, another entry
    for value in range(1, 20):  # recycled ids must not hit the cache
        del a
        gc.collect()
        a = np.full((8, 8, 3), value * 10, np.uint8)
        assert cache.encode(a, client_mod.JPEG_QUALITY) == client_mod.encode_jpeg(a, client_mod.JPEG_QUALITY)
    assert len(cache._items) <= 4
