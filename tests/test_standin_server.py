"""The stand-in over real HTTP on 127.0.0.1: OpenAI shapes, determinism, errors, its own process."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time

import httpx
import pytest

from hime.config import EndpointConfig
from hime.sim.vlm_server import TOKENS_PER_IMAGE, start_standin
from hime.vlm import prompts as P
from hime.vlm.client import OpenAIClient
from hime.vlm.protocol import parse_planner_reply, parse_sentry_reply
from standin_helpers import ScriptedEyes, body, data_url, frame

SCRIPT = {2: {"wrist_place_kind": "box_interior", "wrist_objects": ["red block"], "wrist_over": "left box"}}
OS = ("Three boxes on the table hide one object each. Inspect every box, then put each object on the table "
      "into the box that holds an object of the same colour. Tom's favourite object is whatever ends up "
      "sharing a box with the red block. Finally bring me my favourite object: put it on the plate.")


@pytest.fixture
def server():
    handle = start_standin(seed=7, sentry_miss_rate=0.0, eyes=ScriptedEyes(SCRIPT))
    yield handle
    handle.close()


def test_models_and_chat_through_the_project_client(server) -> None:
    models = httpx.get(f"{server.url}/models").json()
    assert models["object"] == "list" and "hime-standin" in [m["id"] for m in models["data"]]

    async def ask():
        cfg = EndpointConfig(url=server.url, model="some-real-model-name", max_retries=0)
        async with OpenAIClient(cfg, name="sentry") as client:
            msgs = P.sentry_messages("inspect left box", [frame(1), frame(2), frame(2), frame(2)],
                                      P.DEFAULT_SENTRY_CRITERIA)
            return await client.chat(msgs, max_tokens=64)

    result = asyncio.run(ask())
    assert parse_sentry_reply(result.text).done
    assert result.model == "some-real-model-name"
    assert result.prompt_tokens > 2 * TOKENS_PER_IMAGE and 0 < result.completion_tokens < 64
    assert server.stats["sentry"] == 1


def test_same_request_same_answer(server) -> None:
    msgs = P.planner_turn1_messages(P.TaskPrompt(instruction=OS, sentry_criteria="x"), P.PlanList(), [],
                                    [frame(1)], step=0, t=0.0, memory_size=0)
    payload = body(msgs, fmt="JPEG")
    with httpx.Client() as http:
        a = http.post(f"{server.url}/chat/completions", json=payload).json()
        b = http.post(f"{server.url}/chat/completions", json=payload).json()
    assert a["object"] == "chat.completion" and a["choices"][0]["finish_reason"] == "stop"
    assert a["choices"][0]["message"]["content"] == b["choices"][0]["message"]["content"]
    assert a["id"] == b["id"]
    reply = parse_planner_reply(a["choices"][0]["message"]["content"])
    assert "tom" in [op.query for op in reply.operations]
    assert a["usage"]["total_tokens"] == a["usage"]["prompt_tokens"] + a["usage"]["completion_tokens"]


def test_max_tokens_truncates_like_a_server(server) -> None:
    msgs = P.planner_turn1_messages(P.TaskPrompt(instruction=OS, sentry_criteria="x"), P.PlanList(), [],
                                    [frame(1)], step=0, t=0.0, memory_size=0)
    out = httpx.post(f"{server.url}/chat/completions", json=body(msgs, max_tokens=10)).json()
    assert out["choices"][0]["finish_reason"] == "length"
    assert out["usage"]["completion_tokens"] <= 10


@pytest.mark.parametrize(
    ("payload", "fragment"),
    [
        (b"{not json", "not valid JSON"),
        ({"model": "m"}, "messages"),
        ({"model": "m", "messages": [{"role": "wizard", "content": "hi"}]}, "role"),
        ({"model": "m", "messages": [{"role": "user", "content": [
            {"type": "image_url", "image_url": {"url": "data:image/jpeg;base64,AAAA"}}]}]}, "decode"),
        ({"model": "m", "messages": [{"role": "user", "content": [
            {"type": "image_url", "image_url": {"url": "http://example.com/x.jpg"}}]}]}, "data:"),
        ({"model": "m", "stream": True, "messages": [{"role": "user", "content": "hi"}]}, "stream"),
        ({"model": "m", "max_tokens": 0, "messages": [{"role": "user", "content": "hi"}]}, "max_tokens"),
    ],
)
def test_malformed_requests_get_400(server, payload, fragment: str) -> None:
    url = f"{server.url}/chat/completions"
    if isinstance(payload, bytes):
        r = httpx.post(url, content=payload, headers={"Content-Type": "application/json"})
    else:
        r = httpx.post(url, json=payload)
    assert r.status_code == 400
    err = r.json()["error"]
    assert err["type"] == "invalid_request_error" and fragment in err["message"]


def test_unknown_route_is_404(server) -> None:
    assert httpx.get(f"{server.url}/nothing").status_code == 404
    assert httpx.post(f"{server.url}/embeddings", json={}).status_code == 404


def test_png_images_are_accepted(server) -> None:
    msgs = [{"role": "system", "content": P.sentry_system("x")},
            {"role": "user", "content": [{"type": "text", "text": "CURRENT SUBTASK: inspect left box"},
                                         *[part for k in (1, 2, 3) for part in (
                                             {"type": "text", "text": f"Frame {k}:"},
                                             {"type": "image_url", "image_url": {"url": data_url(frame(2))}})]]}]
    r = httpx.post(f"{server.url}/chat/completions", json={"model": "m", "messages": msgs})
    assert r.status_code == 200 and "<status>done</status>" in r.json()["choices"][0]["message"]["content"]


def test_runs_as_its_own_process() -> None:
    proc = subprocess.Popen([sys.executable, "-m", "hime.sim.vlm_server", "--port", "0", "--seed", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert "serving on http://127.0.0.1:" in line, proc.stderr.read() if proc.poll() is not None else line
        url = line.split("serving on ")[1].split()[0]
        deadline = time.monotonic() + 10
        while True:
            try:
                r = httpx.get(f"{url}/models", timeout=2)
                break
            except httpx.TransportError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        assert r.status_code == 200
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0


def test_bad_port_exits_1() -> None:
    with start_standin() as running:
        out = subprocess.run([sys.executable, "-m", "hime.sim.vlm_server", "--port", str(running.port)],
                             capture_output=True, text=True, timeout=30)
    assert out.returncode == 1 and "cannot listen" in out.stderr
