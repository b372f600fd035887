"""Any LeRobot `PreTrainedPolicy` checkpoint on disk as a HiMe `Policy`.

A user fine-tunes the Executor with LeRobot (ACT, Diffusion, SmolVLA, pi0/pi0.5 where the installed
lerobot supports them) on data `hime.record` wrote, and points `--policy lerobot:DIR` at the
output. This module maps HiMe's Observation (named HxWx3 uint8 images, the 7-vector state) onto
the policy's input features by configuration, passes the current subtask as LeRobot's `task`
string (language-conditioned policies tokenise it in their preprocessor; others ignore it), runs
the checkpoint's own pre/post processors (normalisation lives there since lerobot 0.4), and
returns a whole chunk.

Checkpoints are loaded from a local directory only, with `HF_HUB_OFFLINE=1` unless the caller set
it otherwise: a policy that needs the hub at load time (SmolVLA's VLM config, pi0's PaliGemma)
fails with a clear error instead of downloading in the middle of an episode.

Needs the lerobot extra (`make lerobot`, docs/policies.md); importing this module without it
raises ImportError naming that target.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hime.errors import PolicyError
from hime.schema import ACTION_DIM, Observation

os.environ.setdefault("HF_HUB_OFFLINE", "1")

try:
    import torch

    from hime.policies import tvshim

    tvshim.install()  # before lerobot imports torchvision (idempotent; the import already ran it)

    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise ImportError(f"hime.policies.lerobot needs the lerobot extra (make lerobot; docs/policies.md): {e}") from e

log = logging.getLogger(__name__)

DEFAULT_IMAGE_KEYS: dict[str, str] = {"front": "observation.images.front", "wrist": "observation.images.wrist"}
DEFAULT_STATE_KEY = "observation.state"

STATELESS_CHUNK_TYPES = frozenset({"act", "pi0", "pi05", "pi0_fast", "smolvla", "groot", "xvla", "wall_x"})
"""Policies whose `predict_action_chunk` needs nothing but the batch. Others (diffusion, vqbet,
tdmpc) keep an observation history that only `select_action` fills; for them the adapter calls
`select_action` and drains the action queue it filled."""


class LeRobotPolicy:
    """A loaded LeRobot policy with its processors; `infer` returns (H, 7) float64 actions."""

    def __init__(self, policy: Any, preprocessor: Any, postprocessor: Any, *,
                 image_keys: Mapping[str, str] = DEFAULT_IMAGE_KEYS, state_key: str | None = DEFAULT_STATE_KEY,
                 device: str = "cpu") -> None:
        self.policy = policy
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        self.device = device
        config = policy.config
        self.type: str = config.type
        inputs = config.input_features
        visual = {k: f for k, f in inputs.items() if f.type is FeatureType.VISUAL}
        unused = [cam for cam, key in image_keys.items() if key not in visual]
        if unused:
            log.info("cameras %s are not inputs of this %s policy", unused, self.type)
        self.image_keys = {cam: key for cam, key in image_keys.items() if key in visual}
        missing = sorted(set(visual) - set(self.image_keys.values()))
        if missing:
            raise PolicyError(f"the policy needs image inputs {missing}, which image_keys "
                              f"{dict(image_keys)} does not map from a camera")
        self.image_shapes = {key: tuple(visual[key].shape) for key in self.image_keys.values()}
        states = [k for k, f in inputs.items() if f.type is FeatureType.STATE]
        if states and state_key not in states:
            raise PolicyError(f"the policy's state input is {states}, not state_key={state_key!r}")
        self.state_key = state_key if states else None
        if self.state_key is not None and tuple(inputs[self.state_key].shape) != (ACTION_DIM,):
            raise PolicyError(f"the policy's state {self.state_key} has shape {inputs[self.state_key].shape}, "
                              f"HiMe's state is ({ACTION_DIM},)")
        action = config.output_features.get("action")
        if action is None or tuple(action.shape) != (ACTION_DIM,):
            raise PolicyError(f"the policy's action has shape {None if action is None else action.shape}, "
                              f"HiMe's actions are ({ACTION_DIM},)")

    @classmethod
    def from_pretrained(cls, path: str | Path, *, image_keys: Mapping[str, str] = DEFAULT_IMAGE_KEYS,
                        state_key: str | None = DEFAULT_STATE_KEY, device: str = "cpu") -> LeRobotPolicy:
        """Load config, weights and pre/post processors from a `save_pretrained` directory."""
        path = Path(path)
        if not (path / "config.json").is_file():
            raise PolicyError(f"{path} is not a LeRobot checkpoint directory (no config.json); "
                              "HiMe loads checkpoints from disk only")
        try:
            config = PreTrainedConfig.from_pretrained(path)
            config.device = device
            policy = get_policy_class(config.type).from_pretrained(path, config=config)
            policy.to(device)
            policy.eval()
            pre, post = make_pre_post_processors(
                config, pretrained_path=str(path),
                preprocessor_overrides={"device_processor": {"device": device}})
        except PolicyError:
            raise
        except Exception as e:
            raise PolicyError(f"cannot load the LeRobot policy in {path}: {type(e).__name__}: {e}") from e
        log.info("loaded %s policy from %s (%s)", config.type, path, device)
        return cls(policy, pre, post, image_keys=image_keys, state_key=state_key, device=device)

    def reset(self) -> None:
        self.policy.reset()

    def batch(self, obs: Observation, task: str) -> dict[str, Any]:
        """HiMe's observation as the unbatched dict LeRobot's preprocessor takes."""
        out: dict[str, Any] = {"task": task}
        for cam, key in self.image_keys.items():
            if cam not in obs.images:
                raise PolicyError(f"observation has no {cam!r} camera (has {sorted(obs.images)})")
            out[key] = image_tensor(obs.images[cam], self.image_shapes[key])
        if self.state_key is not None:
            out[self.state_key] = torch.as_tensor(np.asarray(obs.state, dtype=np.float32))
        return out

    def infer(self, obs: Observation, task: str) -> np.ndarray:
        """One chunk (H, 7) for this observation and subtask. Blocking: call it in a worker thread."""
        with torch.inference_mode():
            batch = self.preprocessor(self.batch(obs, task))
            if self.type in STATELESS_CHUNK_TYPES:
                chunk = self.policy.predict_action_chunk(batch)
            else:
                chunk = self._drain_select_action(batch)
            actions = self.postprocessor(chunk)
        return np.asarray(actions.detach().to("cpu", torch.float64)).reshape(-1, ACTION_DIM)

    def _drain_select_action(self, batch: dict[str, Any]) -> Any:
        """For history-keeping policies: one `select_action` fills their queue; take all of it."""
        first = self.policy.select_action(batch)
        queue = getattr(self.policy, "_queues", {}).get("action")
        if queue is None:
            queue = getattr(self.policy, "_action_queue", None)
        rest = list(queue) if queue is not None else []
        if queue is not None:
            queue.clear()  # the next infer computes a fresh chunk from a fresh observation
        return torch.stack([first, *rest], dim=1)  # (B, T, D)


def image_tensor(image: np.ndarray, shape: tuple[int, ...]) -> Any:
    """HxWx3 uint8 → 3xHxW float in [0, 1], resized to the feature's (C, H, W) when it differs."""
    if image.ndim != 3 or image.shape[2] != 3:
        raise PolicyError(f"camera image has shape {image.shape}, expected HxWx3")
    t = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
    if tuple(t.shape[1:]) != tuple(shape[1:]):
        t = torch.nn.functional.interpolate(t[None], size=tuple(shape[1:]), mode="bilinear",
                                            antialias=True, align_corners=False)[0]
    return t


def save_random_act(path: str | Path, *, cameras: tuple[str, ...] = ("front", "wrist"), image_hw: tuple[int, int] = (96, 96),
                    action_dim: int = ACTION_DIM, dim_model: int = 32, seed: int = 0) -> Any:
    """Save a small randomly initialised ACT with HiMe's features and made-up stats; return it.

    For smoke tests and benchmarks of the whole path (save → `from_pretrained` → infer) without a
    trained checkpoint or a download: `pretrained_backbone_weights=None` (the ImageNet default
    would fetch from download.pytorch.org). Its actions mean nothing.
    """
    torch.manual_seed(seed)
    inputs = {f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, *image_hw)) for c in cameras}
    inputs[DEFAULT_STATE_KEY] = PolicyFeature(FeatureType.STATE, (ACTION_DIM,))
    cfg = ACTConfig(device="cpu", input_features=inputs,
                    output_features={"action": PolicyFeature(FeatureType.ACTION, (action_dim,))},
                    chunk_size=10, n_action_steps=10, dim_model=dim_model, n_heads=2, dim_feedforward=2 * dim_model,
                    n_encoder_layers=1, n_decoder_layers=1, n_vae_encoder_layers=1, latent_dim=8,
                    pretrained_backbone_weights=None, push_to_hub=False)
    stats: dict[str, dict[str, Any]] = {
        key: {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.25),
              "min": torch.zeros(3, 1, 1), "max": torch.ones(3, 1, 1)}
        for key in inputs if key != DEFAULT_STATE_KEY}
    for key, dim in ((DEFAULT_STATE_KEY, ACTION_DIM), ("action", action_dim)):
        stats[key] = {"mean": torch.linspace(-0.5, 0.5, dim), "std": torch.full((dim,), 0.3),
                      "min": torch.full((dim,), -2.0), "max": torch.full((dim,), 2.0)}
    policy = ACTPolicy(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    for part in (policy, pre, post):
        part.save_pretrained(path)
    return policy
