"""The library's exceptions, one small tree rooted at `HimeError` (as httpx does).

A caller that wants to survive any HiMe failure catches `HimeError`; one that reacts to a
specific cause (retry a Planner turn on a `ProtocolError`, stop on `EndpointUnreachable`) catches
the leaf. Messages name the URL or the device, never an API key.
`hime.config.ConfigError` is part of the same tree (it subclasses `HimeError` and `ValueError`).
"""

from __future__ import annotations


class HimeError(Exception):
    """Base of every exception HiMe raises on purpose."""


# --------------------------------------------------------------------------------------------
# model endpoints


class VLMError(HimeError):
    """A chat (or embeddings) endpoint could not give a usable HTTP answer.

    `url` is the request URL without credentials; `reason` the short cause ("connection refused",
    "read timeout 120 s", "HTTP 503") so callers can build their own message without parsing ours.
    """

    def __init__(self, message: str, *, url: str = "", reason: str = "") -> None:
        super().__init__(message)
        self.url = url
        self.reason = reason
        self.attempts = 0
        """HTTP requests that reached (or tried to reach) the endpoint before this error."""

    def __reduce__(self) -> tuple[object, ...]:
        """Pickle with the attributes (keyword-only arguments defeat Exception's default pickling).

        Errors cross process boundaries when the evaluation runner uses worker processes.
        """
        return (_rebuild, (type(self), self.args, self.__dict__))


def _rebuild(cls: type[VLMError], args: tuple[object, ...], state: dict[str, object]) -> VLMError:
    error = cls.__new__(cls)
    Exception.__init__(error, *args)
    error.__dict__.update(state)
    return error


class EndpointUnreachable(VLMError):
    """Raised when connecting fails (refused, DNS, reset) on every attempt or at the start-up probe."""


class ModelNotServed(VLMError):
    """Raised by the start-up probe when the endpoint answers but does not list the configured model."""


class VLMTimeout(VLMError):
    """Raised when every attempt timed out (connect or read), after the bounded retries."""


class VLMHTTPError(VLMError):
    """Raised on a non-retryable 4xx, or on 429/5xx still failing after the bounded retries.

    `status` is the last HTTP status; `body` a short excerpt of the server's answer (for the log:
    servers put the reason there, e.g. "model does not support images").
    """

    def __init__(self, message: str, *, status: int, body: str = "", url: str = "") -> None:
        super().__init__(message, url=url, reason=f"HTTP {status}")
        self.status = status
        self.body = body


class VLMResponseError(VLMError):
    """Raised when a 2xx answer is not the OpenAI shape: not JSON, no `choices`, no message."""


class EmbeddingError(HimeError):
    """Raised when texts cannot be embedded (endpoint failure, wrong dimension, local model fault)."""


# --------------------------------------------------------------------------------------------
# model replies


class ProtocolError(HimeError, ValueError):
    """Raised when a model's reply is not the wire protocol (no status, truncated plan, ...).

    The reason is the message; the Planner may re-ask the model with it. Subclasses `ValueError`
    because it is, at bottom, bad input text.
    """


# --------------------------------------------------------------------------------------------
# hardware


class RobotError(HimeError):
    """A robot could not be connected, observed or commanded."""


class ServoTimeout(RobotError):
    """Raised when a servo does not answer on the bus within the driver's timeout (after retries)."""


class ServoFault(RobotError):
    """Raised when a servo reports a hardware error (overload, overheating, voltage) or refuses a write."""


class CameraError(RobotError):
    """Raised when a camera cannot be opened or delivers no frame in time."""


# --------------------------------------------------------------------------------------------
# policies


class PolicyError(HimeError):
    """Raised when a policy cannot give a usable action chunk.

    A checkpoint that does not load, a chunk of the wrong shape or with NaNs, an error string from a
    policy server, or a server still unreachable after the bounded reconnects.
    """


class RecordError(HimeError):
    """Raised when an episode cannot be recorded (bad frame, disk, an existing dataset that differs)."""


__all__ = [
    "CameraError",
    "EmbeddingError",
    "EndpointUnreachable",
    "HimeError",
    "ModelNotServed",
    "PolicyError",
    "ProtocolError",
    "RecordError",
    "RobotError",
    "ServoFault",
    "ServoTimeout",
    "VLMError",
    "VLMHTTPError",
    "VLMResponseError",
    "VLMTimeout",
]
