"""Policies behind the `hime.protocols.Policy` seam, and the chunk scheduler between them and the loop.

Importing this package is cheap: the LeRobot adapter (torch) and the openpi adapter (websockets)
are imported from their modules, `hime.policies.lerobot` and `hime.policies.openpi`, when used.
"""

from hime.policies.chunking import ChunkScheduler, ChunkStats, validate_chunk

__all__ = ["ChunkScheduler", "ChunkStats", "validate_chunk"]
