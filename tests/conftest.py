"""Suite-wide settings: headless MuJoCo, offline hubs, no stray network."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
for _key in ("OPENAI_API_KEY", "HIME_PLANNER_API_KEY", "HIME_SENTRY_API_KEY", "HIME_EMBED_API_KEY"):
    os.environ.pop(_key, None)
