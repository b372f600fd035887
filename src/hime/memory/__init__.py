"""The memory hierarchy: working memory (recent frames), contextual memory (facts), embedders."""

from hime.memory.contextual import (
    ApplyResult,
    ContextualMemory,
    Hit,
    InvalidMemoryOperation,
    MemoryStoreError,
    MemoryWriteError,
)
from hime.memory.embedders import HashingEmbedder, MiniLMEmbedder, OpenAIEmbedder, make_embedder
from hime.memory.policies import present

__all__ = [
    "ApplyResult",
    "ContextualMemory",
    "HashingEmbedder",
    "Hit",
    "InvalidMemoryOperation",
    "MemoryStoreError",
    "MemoryWriteError",
    "MiniLMEmbedder",
    "OpenAIEmbedder",
    "make_embedder",
    "present",
]
