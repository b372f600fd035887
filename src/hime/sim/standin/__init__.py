"""The stand-in VLM: an OpenAI-compatible server that reasons from what a request carries.

`brain` answers; `request` decodes the HTTP body; `understand`, `facts`, `reasoning` read the
words and hold the task knowledge; `eyes` adapts `hime.sim.perception`. The HTTP server and its
start API live in `hime.sim.vlm_server`.
"""

from hime.sim.standin.brain import DEFAULT_MISS_RATE, Brain
from hime.sim.standin.request import BadRequest, ChatRequest, decode_request

__all__ = ["DEFAULT_MISS_RATE", "BadRequest", "Brain", "ChatRequest", "decode_request"]
