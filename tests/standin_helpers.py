"""Scripted eyes and request encoding for the stand-in tests.

The brain's perception is injected: each test frame is a flat image whose grey level encodes an
index into a table of scripted sightings (a fake *response* of perception, not a fake library),
so the brain's reasoning is tested apart from pixel reading. Requests go through the real
encoding (PNG/JPEG data URLs) and the real request decoder.
"""

from __future__ import annotations

import base64
import io
from collections.abc import Sequence
from typing import Any

import numpy as np
from PIL import Image

from hime.sim.standin.eyes import Eyes
from hime.sim.standin.request import ChatRequest, decode_request

STEP = 8


def frame(code: int, size: tuple[int, int] = (16, 32)) -> np.ndarray:
    """A flat frame whose level encodes `code` (robust to JPEG: the mean survives)."""
    return np.full((*size, 3), code * STEP, np.uint8)


class ScriptedEyes(Eyes):
    """Eyes whose sightings are scripted per frame code; unknown codes see nothing."""

    def __init__(self, script: dict[int, dict[str, Any]]) -> None:
        self.script = script
        self.looked: list[int] = []
        super().__init__(see=self._see)

    def _see(self, image: np.ndarray, vocabulary: Sequence[str] | None) -> dict[str, Any]:
        code = round(float(image.mean()) / STEP)
        self.looked.append(code)
        return self.script.get(code, {})


def data_url(image: np.ndarray, fmt: str = "PNG") -> str:
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format=fmt)
    mime = "jpeg" if fmt == "JPEG" else fmt.lower()
    return f"data:image/{mime};base64," + base64.b64encode(buf.getvalue()).decode()


def to_openai(messages: list[dict[str, Any]], fmt: str = "PNG") -> list[dict[str, Any]]:
    """Our message format (ndarray image parts) -> the standard OpenAI one, as the client sends it."""
    out = []
    for m in messages:
        content = m["content"]
        if isinstance(content, list):
            content = [
                {"type": "image_url", "image_url": {"url": data_url(p["image"], fmt)}} if p["type"] == "image" else p
                for p in content
            ]
        out.append({"role": m["role"], "content": content})
    return out


def body(messages: list[dict[str, Any]], fmt: str = "PNG", **extra: Any) -> dict[str, Any]:
    return {"model": "any-model", "messages": to_openai(messages, fmt), **extra}


def request(messages: list[dict[str, Any]], fmt: str = "PNG") -> ChatRequest:
    return decode_request(body(messages, fmt))
