"""HiMe: hierarchical embodied memory for long-horizon robot control.

The public surface. Heavy parts (chromadb, MuJoCo, LeRobot) are imported on first use, so
`import hime` stays quick for a script that only parses replies or builds a config.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from hime.agent import Agent, EpisodeHooks, NoHooks, fact_hit
from hime.clock import ClockDeadlock, Signal, SimClock, WallClock
from hime.config import METHODS, AgentConfig, ConfigError, EndpointConfig, LatencyModel
from hime.errors import (
    CameraError,
    EmbeddingError,
    EndpointUnreachable,
    HimeError,
    ModelNotServed,
    PolicyError,
    ProtocolError,
    RobotError,
    ServoFault,
    ServoTimeout,
    VLMError,
    VLMHTTPError,
    VLMResponseError,
    VLMTimeout,
)
from hime.memory.procedural import ProceduralMemory
from hime.memory.working import WorkingMemory, composite
from hime.protocols import Clock, Embedder, MemoryStore, Policy, Robot, VLMClient
from hime.schema import (
    ChatResult,
    EpisodeSummary,
    Frame,
    MemoryOperation,
    MemoryRecord,
    Observation,
    PlanItem,
    PlanList,
    PlannerReply,
    RecordEvent,
    SentryVerdict,
)
from hime.vlm.prompts import TaskPrompt
from hime.vlm.protocol import (
    parse_flat_reply,
    parse_planner_reply,
    parse_sentry_reply,
    parse_transient_reply,
    render_planner_reply,
    render_sentry_reply,
)

_LAZY = {
    "ContextualMemory": "hime.memory.contextual",
    "MemoryStoreError": "hime.memory.contextual",
    "MemoryWriteError": "hime.memory.contextual",
    "InvalidMemoryOperation": "hime.memory.contextual",
    "MiniLMEmbedder": "hime.memory.embedders",
    "OpenAIEmbedder": "hime.memory.embedders",
    "HashingEmbedder": "hime.memory.embedders",
    "OpenAIClient": "hime.vlm.client",
    "ChunkScheduler": "hime.policies.chunking",
    "SimEpisode": "hime.sim.harness",
    "start_standin": "hime.sim.vlm_server",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hime' has no attribute {name!r}")


__version__ = "0.1.0"

__all__ = [
    "METHODS",
    "Agent",
    "AgentConfig",
    "CameraError",
    "ChatResult",
    "ChunkScheduler",
    "Clock",
    "ClockDeadlock",
    "ConfigError",
    "ContextualMemory",
    "Embedder",
    "EmbeddingError",
    "EndpointConfig",
    "EndpointUnreachable",
    "EpisodeHooks",
    "EpisodeSummary",
    "Frame",
    "HashingEmbedder",
    "HimeError",
    "LatencyModel",
    "MemoryOperation",
    "MemoryRecord",
    "MemoryStore",
    "MiniLMEmbedder",
    "ModelNotServed",
    "NoHooks",
    "Observation",
    "OpenAIClient",
    "OpenAIEmbedder",
    "PlanItem",
    "PlanList",
    "PlannerReply",
    "Policy",
    "PolicyError",
    "ProceduralMemory",
    "ProtocolError",
    "RecordEvent",
    "Robot",
    "RobotError",
    "SentryVerdict",
    "ServoFault",
    "ServoTimeout",
    "Signal",
    "SimClock",
    "SimEpisode",
    "TaskPrompt",
    "VLMClient",
    "VLMError",
    "VLMHTTPError",
    "VLMResponseError",
    "VLMTimeout",
    "WallClock",
    "WorkingMemory",
    "composite",
    "fact_hit",
    "parse_flat_reply",
    "parse_planner_reply",
    "parse_sentry_reply",
    "parse_transient_reply",
    "render_planner_reply",
    "render_sentry_reply",
    "start_standin",
]
