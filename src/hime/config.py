"""AgentConfig and the paper's methods as configuration presets.

Every baseline and ablation of the paper is a set of overrides on one `AgentConfig`; the loop
code never branches on a method's name. A research script can start from a preset and change
any field: `AgentConfig.preset("hime", sentry_every=5)`.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hime.errors import HimeError


class ConfigError(HimeError, ValueError):
    """A configuration that cannot run: unknown method, bad value, unreadable file."""


class EndpointConfig(BaseModel):
    """An OpenAI-compatible endpoint. `url=None` means the built-in stand-in VLM server."""

    model_config = ConfigDict(extra="forbid")

    url: str | None = None
    model: str = "hime-standin"
    api_key_env: tuple[str, ...] = ("OPENAI_API_KEY",)
    temperature: float = Field(0.6, ge=0.0, le=2.0)
    max_tokens: int = Field(1024, gt=0)
    timeout_s: float = Field(120.0, gt=0)
    connect_timeout_s: float = Field(5.0, gt=0)
    max_retries: int = Field(3, ge=0, le=10)
    backoff_s: float = Field(0.5, ge=0)
    backoff_max_s: float = Field(8.0, ge=0)
    concurrency: int = Field(4, ge=1)

    def api_key(self) -> str | None:
        """The key from the environment only: never from a file, a flag or a trace."""
        for name in self.api_key_env:
            value = os.environ.get(name)
            if value:
                return value
        return None


class LatencyModel(BaseModel):
    """Virtual seconds a model's reply costs on the simulated clock, from what the server reports.

    Defaults approximate GPT-4o-class endpoints (paper, appendix: several seconds per Planner turn);
    on the wall clock the real latency is used and this is ignored.
    """

    base_s: float = 0.6
    per_prompt_token_s: float = 0.00005
    per_completion_token_s: float = 0.012
    per_image_s: float = 0.08

    def seconds(self, prompt_tokens: int, completion_tokens: int, images: int) -> float:
        return (self.base_s + self.per_prompt_token_s * prompt_tokens
                + self.per_completion_token_s * completion_tokens + self.per_image_s * images)


MemoryPolicy = Literal["none", "active", "append_only", "fifo", "limited_active", "flat"]
Modality = Literal["mixed", "text_only", "image_only"]
PlannerKind = Literal["hime", "transient", "flat", "oracle"]
FrameMode = Literal["subtask", "recent", "latest"]


class AgentConfig(BaseModel):
    """Everything that shapes an episode. Defaults are the paper's `hime` setting."""

    model_config = ConfigDict(extra="forbid")

    method: str = "hime"
    # Executor (transient memory)
    control_hz: float = Field(10.0, gt=0)
    chunk_size: int = Field(10, ge=1)
    execute_steps: int = Field(5, ge=1)
    prefetch: bool = True
    blend: Literal["latest", "weighted_average"] = "latest"
    max_steps: int = Field(2000, ge=1)
    # Sentry (working memory)
    sentry_enabled: bool = True
    sentry_every: int = Field(10, ge=1)
    sentry_window: int = Field(8, ge=1)
    # Planner (episodic memory)
    planner_kind: PlannerKind = "hime"
    planner_frames: int = Field(8, ge=1)
    planner_frame_mode: FrameMode = "subtask"
    periodic_every: int | None = Field(None, ge=1)
    fallback_every: int | None = Field(300, ge=1)
    pending_policy: Literal["hold", "continue"] = "hold"
    reask_on_error: int = Field(1, ge=0)
    # Contextual memory
    memory: MemoryPolicy = "active"
    memory_budget: int | None = Field(None, ge=1)
    modality: Modality = "mixed"
    query_k: int = Field(5, ge=1)
    flat_keyframes: int = Field(8, ge=1)
    flat_merge_distance: int = Field(5, ge=0)
    # Endpoints
    planner: EndpointConfig = Field(default_factory=lambda: EndpointConfig(
        api_key_env=("HIME_PLANNER_API_KEY", "OPENAI_API_KEY"), max_tokens=2048))
    sentry: EndpointConfig = Field(default_factory=lambda: EndpointConfig(
        api_key_env=("HIME_SENTRY_API_KEY", "OPENAI_API_KEY"), max_tokens=256))
    embed: EndpointConfig | None = None
    planner_latency: LatencyModel = Field(default_factory=LatencyModel)
    sentry_latency: LatencyModel = Field(default_factory=lambda: LatencyModel(
        base_s=0.25, per_completion_token_s=0.004, per_image_s=0.03))

    @model_validator(mode="after")
    def _consistent(self) -> AgentConfig:
        if self.execute_steps > self.chunk_size:
            raise ValueError(f"execute_steps ({self.execute_steps}) exceeds chunk_size ({self.chunk_size})")
        if not self.sentry_enabled and self.periodic_every is None:
            raise ValueError("with the Sentry off the Planner needs periodic_every")
        if self.memory in ("fifo", "limited_active") and self.memory_budget is None:
            raise ValueError(f"memory policy {self.memory!r} needs memory_budget")
        return self

    @property
    def uses_contextual_memory(self) -> bool:
        return self.memory not in ("none", "flat")

    @classmethod
    def preset(cls, method: str, **overrides: Any) -> AgentConfig:
        if method not in METHODS:
            raise ConfigError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
        fields = {**METHODS[method], "method": method, **overrides}
        try:
            return cls(**fields)
        except ValidationError as exc:
            raise ConfigError(str(exc)) from exc

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> AgentConfig:
        """A TOML file of AgentConfig fields; `method = "..."` picks the preset it starts from."""
        try:
            data = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"cannot read config {path}: {exc}") from exc
        data = {**data, **overrides}
        return cls.preset(data.pop("method", "hime"), **data)


PERIODIC_EVERY = 50
"""Steps between Planner calls for the methods without a Sentry (5 s at 10 Hz)."""

METHODS: dict[str, dict[str, Any]] = {
    "hime": {},
    "hime_wo_sentry": {"sentry_enabled": False, "periodic_every": PERIODIC_EVERY,
                       "planner_frame_mode": "recent", "pending_policy": "continue"},
    "transient": {"sentry_enabled": False, "periodic_every": PERIODIC_EVERY, "planner_kind": "transient",
                  "memory": "none", "planner_frame_mode": "latest", "planner_frames": 1,
                  "pending_policy": "continue"},
    "transient_sentry": {"planner_kind": "transient", "memory": "none", "planner_frame_mode": "latest",
                         "planner_frames": 1},
    "flat_memory": {"sentry_enabled": False, "periodic_every": PERIODIC_EVERY, "planner_kind": "flat",
                    "memory": "flat", "planner_frame_mode": "recent",
                    "pending_policy": "continue"},
    "oracle": {"planner_kind": "oracle", "memory": "none"},
    "only_text": {"modality": "text_only"},
    "only_image": {"modality": "image_only"},
    "no_management": {"memory": "append_only"},
    "fifo": {"memory": "fifo", "memory_budget": 8},
    "limited_active": {"memory": "limited_active", "memory_budget": 8},
}
