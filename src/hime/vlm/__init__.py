"""Talking to the models: the OpenAI-compatible client and the wire protocol of their replies."""

from hime.errors import (
    EndpointUnreachable,
    ModelNotServed,
    ProtocolError,
    VLMError,
    VLMHTTPError,
    VLMResponseError,
    VLMTimeout,
)
from hime.vlm.client import OpenAIClient, RequestStat, encode_jpeg, normalize_base_url
from hime.vlm.http import make_http_client, post_json
from hime.vlm.protocol import (
    clean_subtask_text,
    current_subtask_text,
    normalize_tags,
    parse_flat_reply,
    parse_planner_reply,
    parse_sentry_reply,
    parse_transient_reply,
    render_flat_reply,
    render_planner_reply,
    render_sentry_reply,
    render_transient_reply,
)

__all__ = [
    "EndpointUnreachable",
    "ModelNotServed",
    "OpenAIClient",
    "ProtocolError",
    "RequestStat",
    "VLMError",
    "VLMHTTPError",
    "VLMResponseError",
    "VLMTimeout",
    "clean_subtask_text",
    "current_subtask_text",
    "encode_jpeg",
    "make_http_client",
    "normalize_base_url",
    "normalize_tags",
    "parse_flat_reply",
    "parse_planner_reply",
    "parse_sentry_reply",
    "parse_transient_reply",
    "post_json",
    "render_flat_reply",
    "render_planner_reply",
    "render_sentry_reply",
    "render_transient_reply",
]
