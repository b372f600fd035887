"""Decode an OpenAI chat-completions request into text and pixels, as a VLM server would.

The stand-in sees exactly what a real server sees: the JSON body with `image_url` data URLs. It
decodes the JPEG/PNG with Pillow and keeps, for each image, the text part right before it (the
prompts announce every image: "Frame 3:", "IMG#1 (record 7):"), because that label is what lets
a model refer to an image by number.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import io
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

MAX_IMAGES = 64
"""A request with more images than this is refused: no prompt of ours sends that many."""


class BadRequest(ValueError):
    """A request the server answers with HTTP 400; `param` names the offending field."""

    def __init__(self, message: str, param: str | None = None) -> None:
        super().__init__(message)
        self.param = param


@dataclass
class LabelledImage:
    label: str
    """The text part just before the image, e.g. "Frame 3:" (empty when none)."""
    pixels: np.ndarray


@dataclass
class Turn:
    role: str
    text: str
    images: list[LabelledImage] = field(default_factory=list)


@dataclass
class ChatRequest:
    model: str
    turns: list[Turn]
    max_tokens: int | None
    digest: str
    """A hash of the whole body: seeds the answer's randomness so a request repeats exactly."""

    @property
    def system(self) -> str:
        return "\n".join(t.text for t in self.turns if t.role == "system")

    @property
    def image_count(self) -> int:
        return sum(len(t.images) for t in self.turns)


def decode_image(url: str, where: str) -> np.ndarray:
    if not url.startswith("data:"):
        raise BadRequest(f"{where}: only data: URLs are supported (no network access)", "messages")
    head, sep, payload = url.partition(",")
    if not sep or ";base64" not in head:
        raise BadRequest(f"{where}: expected a base64 data URL", "messages")
    try:
        raw = base64.b64decode(payload, validate=True)
        with Image.open(io.BytesIO(raw)) as img:
            return np.asarray(img.convert("RGB"))
    except (binascii.Error, ValueError) as exc:
        raise BadRequest(f"{where}: invalid base64 image data ({exc})", "messages") from exc
    except (UnidentifiedImageError, OSError) as exc:
        raise BadRequest(f"{where}: cannot decode the image ({exc})", "messages") from exc


def _content(content: Any, where: str, budget: list[int]) -> tuple[str, list[LabelledImage]]:
    if content is None:
        return "", []
    if isinstance(content, str):
        return content, []
    if not isinstance(content, list):
        raise BadRequest(f"{where}.content must be a string or a list of parts", "messages")
    texts: list[str] = []
    images: list[LabelledImage] = []
    last_text = ""
    for j, part in enumerate(content):
        pw = f"{where}.content[{j}]"
        if not isinstance(part, dict) or not isinstance(part.get("type"), str):
            raise BadRequest(f"{pw} must be an object with a 'type'", "messages")
        kind = part["type"]
        if kind == "text":
            text = part.get("text")
            if not isinstance(text, str):
                raise BadRequest(f"{pw}.text must be a string", "messages")
            texts.append(text)
            last_text = text.strip()
        elif kind == "image_url":
            spec = part.get("image_url")
            url = spec.get("url") if isinstance(spec, dict) else spec
            if not isinstance(url, str):
                raise BadRequest(f"{pw}.image_url.url must be a string", "messages")
            budget[0] += 1
            if budget[0] > MAX_IMAGES:
                raise BadRequest(f"too many images (more than {MAX_IMAGES})", "messages")
            images.append(LabelledImage(last_text, decode_image(url, pw)))
            last_text = ""
        else:
            raise BadRequest(f"{pw}: unsupported content part type {kind!r}", "messages")
    return "\n".join(texts), images


def decode_request(body: Any) -> ChatRequest:
    """Validate the request the way OpenAI-compatible servers do and return its turns."""
    if not isinstance(body, dict):
        raise BadRequest("the request body must be a JSON object")
    messages = body.get("messages")
    if not isinstance(messages, list) or not messages:
        raise BadRequest("'messages' must be a non-empty list", "messages")
    model = body.get("model", "")
    if not isinstance(model, str):
        raise BadRequest("'model' must be a string", "model")
    max_tokens = body.get("max_tokens", body.get("max_completion_tokens"))
    if max_tokens is not None and (not isinstance(max_tokens, int) or isinstance(max_tokens, bool) or max_tokens < 1):
        raise BadRequest("'max_tokens' must be a positive integer", "max_tokens")
    turns: list[Turn] = []
    budget = [0]
    hasher = hashlib.sha256()
    for i, message in enumerate(messages):
        where = f"messages[{i}]"
        if not isinstance(message, dict):
            raise BadRequest(f"{where} must be an object", "messages")
        role = message.get("role")
        if role not in ("system", "user", "assistant", "developer", "tool"):
            raise BadRequest(f"{where}.role {role!r} is not a chat role", "messages")
        text, images = _content(message.get("content"), where, budget)
        turns.append(Turn("system" if role == "developer" else role, text, images))
        hasher.update(f"{role}\x00{text}\x00".encode())
        for im in images:
            hasher.update(np.ascontiguousarray(im.pixels[::8, ::8]).tobytes())
    if not any(t.role == "user" for t in turns):
        raise BadRequest("the conversation has no user message", "messages")
    return ChatRequest(model=model, turns=turns, max_tokens=max_tokens, digest=hasher.hexdigest())
