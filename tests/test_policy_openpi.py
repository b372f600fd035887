"""OpenPIPolicy against a loopback server speaking openpi's websocket protocol."""

from __future__ import annotations

import asyncio
import importlib.util
import socket
import threading
import time

import numpy as np
import pytest

from hime.errors import PolicyError
from hime.policies import ChunkScheduler
from hime.policies.openpi import OpenPIPolicy, packb, unpackb
from hime.schema import ACTION_DIM, Observation
from policy_helpers import LoopbackOpenPIServer

TASK = "pick up red block from table and place it to left box"


def cam_obs(step: int = 0, size: int = 224) -> Observation:
    rng = np.random.default_rng(step)
    images = {c: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for c in ("front", "wrist")}
    return Observation(images=images, state=np.linspace(-1, 1, ACTION_DIM), step=step, t=step / 10)


def chunk_from_state(request: dict) -> np.ndarray:
    """The server's answer depends on what it was sent: actions = state + row index."""
    return (request["observation/state"][None, :] + np.arange(10)[:, None]).astype(np.float32)


def test_round_trip_sends_openpi_keys_and_returns_the_chunk() -> None:
    with LoopbackOpenPIServer(chunk_from_state) as server:
        policy = OpenPIPolicy("127.0.0.1", server.port)
        obs = cam_obs()
        chunk = policy.infer(obs, TASK)
        policy.close()
    assert policy.metadata == {"action_horizon": 10, "robot": "wx250s"}
    (req,) = server.requests
    assert set(req) == {"observation/image", "observation/wrist_image", "observation/state", "prompt"}
    assert req["prompt"] == TASK
    np.testing.assert_array_equal(req["observation/image"], obs.images["front"])
    np.testing.assert_array_equal(req["observation/wrist_image"], obs.images["wrist"])
    assert req["observation/image"].dtype == np.uint8 and req["observation/state"].dtype == np.float32
    np.testing.assert_allclose(chunk, obs.state[None, :] + np.arange(10)[:, None], rtol=1e-6)
    assert chunk.shape == (10, ACTION_DIM) and policy.last_timing == {"infer_ms": 1.5}
    assert server.headers == [None]


def test_small_images_are_letterboxed_to_224_and_extra_keys_sent() -> None:
    with LoopbackOpenPIServer() as server:
        policy = OpenPIPolicy("127.0.0.1", server.port, state_key=None, extra={"observation/robot": "wx250s"},
                              image_keys={"front": "observation/image"})
        obs = Observation(images={"front": np.full((112, 168, 3), 200, np.uint8)}, state=np.zeros(7))
        policy.infer(obs, "reset")
        policy.close()
    (req,) = server.requests
    assert set(req) == {"observation/image", "observation/robot", "prompt"}
    img = req["observation/image"]
    assert img.shape == (224, 224, 3)
    assert img[0, 0].tolist() == [0, 0, 0] and img[112, 112].tolist() == [200, 200, 200]  # padded, not stretched


def test_api_key_header_and_rejection() -> None:
    with LoopbackOpenPIServer(api_key="s3cret") as server:
        good = OpenPIPolicy("127.0.0.1", server.port, api_key="s3cret")
        good.infer(cam_obs(), TASK)
        good.close()
        bad = OpenPIPolicy("127.0.0.1", server.port, api_key="wrong", connect_attempts=5, backoff_s=0.01)
        with pytest.raises(PolicyError, match="API key"):
            bad.infer(cam_obs(), TASK)
        assert "wrong" not in repr(bad) and "s3cret" not in repr(good)
    assert server.headers == ["Api-Key s3cret", "Api-Key wrong"]  # refused at once, not retried


def test_dropped_connection_is_reopened_and_the_request_resent() -> None:
    with LoopbackOpenPIServer(chunk_from_state, drop_after=1) as server:
        policy = OpenPIPolicy("127.0.0.1", server.port, backoff_s=0.01)
        first = policy.infer(cam_obs(0), TASK)
        time.sleep(0.05)  # the server has closed its side
        second = policy.infer(cam_obs(1), TASK)
        policy.close()
    np.testing.assert_allclose(first, second)
    assert policy.connections == 2 and server.connections == 2


def test_server_error_text_becomes_policy_error_then_recovers() -> None:
    with LoopbackOpenPIServer(fail_on={0}) as server:
        policy = OpenPIPolicy("127.0.0.1", server.port, backoff_s=0.01)
        with pytest.raises(PolicyError, match="state has 6 dims"):
            policy.infer(cam_obs(), TASK)
        assert policy.infer(cam_obs(), TASK).shape == (10, ACTION_DIM)  # a new connection
        policy.close()
    assert server.connections == 2


def test_bad_reply_shape_is_policy_error() -> None:
    with LoopbackOpenPIServer(lambda req: np.zeros((10, 32), np.float32)) as server:
        policy = OpenPIPolicy("127.0.0.1", server.port)
        with pytest.raises(PolicyError, match=r"shape \(10, 32\)"):
            policy.infer(cam_obs(), TASK)
        policy.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_waits_with_backoff_for_a_server_that_starts_late_and_gives_up_on_none() -> None:
    port = free_port()
    policy = OpenPIPolicy("127.0.0.1", port, connect_attempts=8, backoff_s=0.05, max_backoff_s=0.2)
    result: dict = {}
    t = threading.Thread(target=lambda: result.setdefault("meta", policy.connect()))
    t.start()
    time.sleep(0.3)
    with LoopbackOpenPIServer(port=port) as server:
        t.join(5)
        assert result["meta"]["robot"] == "wx250s" and server.connections == 1
        policy.close()
    nobody = OpenPIPolicy("127.0.0.1", free_port(), connect_attempts=3, backoff_s=0.01)
    t0 = time.monotonic()
    with pytest.raises(PolicyError, match="unreachable after 3 attempts"):
        nobody.infer(cam_obs(), TASK)
    assert time.monotonic() - t0 < 2


async def test_scheduler_over_openpi_runs_off_the_loop() -> None:
    with LoopbackOpenPIServer(chunk_from_state) as server:
        sched = ChunkScheduler(OpenPIPolicy("127.0.0.1", server.port), control_hz=50)
        actions = []
        for step in range(12):
            actions.append(await sched.next_action(cam_obs(step), TASK))
            await asyncio.sleep(0.02)
        await sched.aclose()
    assert sched.stalls == 0 and sched.chunks >= 2
    assert all(r["prompt"] == TASK for r in server.requests)
    assert np.isfinite(np.array(actions)).all()


def test_codec_round_trips_arrays_and_scalars() -> None:
    data = {"a": np.arange(6, dtype=np.int16).reshape(2, 3), "s": np.float32(1.5), "t": "x", "n": [1, 2]}
    out = unpackb(packb(data))
    np.testing.assert_array_equal(out["a"], data["a"])
    assert out["a"].dtype == np.int16 and out["a"].flags.writeable
    assert out["s"] == np.float32(1.5) and isinstance(out["s"], np.float32)
    with pytest.raises(TypeError):
        packb({"o": np.array([object()])})


@pytest.mark.lerobot
@pytest.mark.skipif(importlib.util.find_spec("openpi_client") is None,
                    reason="openpi-client is not installed (make lerobot installs it --no-deps)")
def test_codec_matches_openpi_client() -> None:
    from openpi_client import msgpack_numpy

    obs = {"observation/image": np.zeros((4, 4, 3), np.uint8), "state": np.float32(2.0), "prompt": "p"}
    theirs = msgpack_numpy.unpackb(packb(obs))
    np.testing.assert_array_equal(theirs["observation/image"], obs["observation/image"])
    assert theirs["state"] == 2.0 and theirs["prompt"] == "p"
    ours = unpackb(msgpack_numpy.packb({"actions": np.ones((10, 7), np.float32)}))
    np.testing.assert_array_equal(ours["actions"], np.ones((10, 7)))
    assert packb(obs) == msgpack_numpy.packb(obs)  # byte-identical requests
