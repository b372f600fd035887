"""Shared pieces of the policy tests: a slow policy whose chunks say where they came from.

`CountingPolicy` is a real Policy object (only its answers are made up): action i of the chunk
inferred from an observation at step s is `[s + i, s, task_id, ...]`, so a test can tell, for
every executed action, whether it was aligned to its tick (column 0 == tick) and which
observation and task produced it.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from hime.schema import ACTION_DIM, Observation

TINY = np.zeros((8, 8, 3), dtype=np.uint8)


def obs_at(step: int, period: float = 0.1) -> Observation:
    return Observation(images={"front": TINY, "wrist": TINY}, state=np.zeros(ACTION_DIM), step=step,
                       t=step * period)


class CountingPolicy:
    def __init__(self, latency_s: float = 0.0, horizon: int = 10, fail_on_calls: set[int] | None = None) -> None:
        self.latency_s = latency_s
        self.horizon = horizon
        self.fail_on_calls = fail_on_calls or set()
        self.calls: list[tuple[int, str]] = []
        self.resets = 0
        self.task_ids: dict[str, int] = {}
        self._busy = threading.Lock()
        self.overlapped = False  # set if two infer() calls ever ran at once

    def reset(self) -> None:
        self.resets += 1

    def infer(self, obs: Observation, task: str) -> np.ndarray:
        if not self._busy.acquire(blocking=False):
            self.overlapped = True
            self._busy.acquire()
        try:
            n = len(self.calls)
            self.calls.append((obs.step, task))
            if self.latency_s:
                time.sleep(self.latency_s)
            if n in self.fail_on_calls:
                raise RuntimeError(f"injected failure on call {n}")
            tid = self.task_ids.setdefault(task, len(self.task_ids) + 1)
            chunk = np.zeros((self.horizon, ACTION_DIM))
            chunk[:, 0] = obs.step + np.arange(self.horizon)
            chunk[:, 1] = obs.step
            chunk[:, 2] = tid
            return chunk
        finally:
            self._busy.release()


class LoopbackOpenPIServer:
    """An openpi-style websocket policy server on 127.0.0.1, written from openpi's server.

    Its msgpack-numpy codec is written out here by hand (the bytes-keyed `__ndarray__` maps
    openpi's `msgpack_numpy` produces), independent of hime's, so a symmetric bug on the client
    side cannot pass. Each request is recorded decoded; `reply(request) -> actions` makes the
    answer. `drop_after` closes the connection after that many replies (a network drop);
    `fail_on` answers those request numbers with a traceback text frame and closes, as openpi does.
    """

    def __init__(self, reply=None, *, port: int = 0, metadata: dict | None = None, api_key: str | None = None,
                 drop_after: int | None = None, fail_on: set[int] | None = None) -> None:
        from websockets.sync.server import serve

        self.reply = reply or (lambda req: np.tile(np.arange(ACTION_DIM, dtype=np.float32), (10, 1)))
        self.metadata = metadata if metadata is not None else {"action_horizon": 10, "robot": "wx250s"}
        self.api_key = api_key
        self.drop_after = drop_after
        self.fail_on = fail_on or set()
        self.requests: list[dict] = []
        self.headers: list[str | None] = []
        self.connections = 0
        self._server = serve(self._handle, "127.0.0.1", port, compression=None, max_size=None,
                             process_request=self._check_key)
        self.port = self._server.socket.getsockname()[1]
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._server.shutdown()
        self._thread.join(5)

    def __enter__(self) -> LoopbackOpenPIServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # openpi's wire format, by hand
    @staticmethod
    def pack(obj: object) -> bytes:
        import msgpack

        def default(o: object) -> object:
            if isinstance(o, np.ndarray):
                return {b"__ndarray__": True, b"data": o.tobytes(), b"dtype": o.dtype.str, b"shape": o.shape}
            raise TypeError(type(o))

        return msgpack.packb(obj, default=default)

    @staticmethod
    def unpack(data: bytes) -> dict:
        import msgpack

        def hook(d: dict) -> object:
            if b"__ndarray__" in d:
                return np.ndarray(buffer=d[b"data"], dtype=np.dtype(d[b"dtype"]), shape=d[b"shape"])
            return d

        return msgpack.unpackb(data, object_hook=hook)

    def _check_key(self, connection, request):  # type: ignore[no-untyped-def]
        header = request.headers.get("Authorization")
        self.headers.append(header)
        if self.api_key is not None and header != f"Api-Key {self.api_key}":
            import http

            return connection.respond(http.HTTPStatus.UNAUTHORIZED, "bad key\n")
        return None

    def _handle(self, ws) -> None:  # type: ignore[no-untyped-def]
        self.connections += 1
        ws.send(self.pack(self.metadata))
        for replies, message in enumerate(ws, start=1):
            request = self.unpack(message)
            n = len(self.requests)
            self.requests.append(request)
            if n in self.fail_on:
                ws.send("Traceback (most recent call last):\n  File ...\nValueError: state has 6 dims, expected 7\n")
                ws.close(1011, "Internal server error. Traceback included in previous frame.")
                return
            ws.send(self.pack({"actions": np.asarray(self.reply(request)),
                               "server_timing": {"infer_ms": 1.5}}))
            if self.drop_after is not None and replies >= self.drop_after:
                ws.close()
                return


def save_random_diffusion(path: object, image_hw: tuple[int, int] = (32, 32)) -> None:
    """A tiny random Diffusion policy (keeps an observation history: the select_action path)."""
    from hime.policies import tvshim

    tvshim.install()

    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(0)
    inputs = {"observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, *image_hw)),
              "observation.state": PolicyFeature(FeatureType.STATE, (ACTION_DIM,))}
    cfg = DiffusionConfig(device="cpu", input_features=inputs,
                          output_features={"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))},
                          down_dims=(16, 32), diffusion_step_embed_dim=16, num_inference_steps=3,
                          spatial_softmax_num_keypoints=8, n_groups=4, pretrained_backbone_weights=None,
                          crop_shape=None, push_to_hub=False)
    stats = {"observation.images.front": {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.25)},
             "observation.state": {"min": torch.full((ACTION_DIM,), -2.0), "max": torch.full((ACTION_DIM,), 2.0)},
             "action": {"min": torch.full((ACTION_DIM,), -2.0), "max": torch.full((ACTION_DIM,), 2.0)}}
    policy = DiffusionPolicy(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    for part in (policy, pre, post):
        part.save_pretrained(path)
