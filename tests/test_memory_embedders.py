"""Embedders: the real local MiniLM (ONNX int8), an OpenAI-compatible endpoint served by a real
HTTP server on 127.0.0.1, and the hashing double. Failures raise; never a zero vector."""

from __future__ import annotations

import asyncio
import base64
import socket

import numpy as np
import pytest

from hime.config import EndpointConfig
from hime.errors import EmbeddingError
from hime.memory import ContextualMemory, HashingEmbedder, MiniLMEmbedder, OpenAIEmbedder, make_embedder
from memory_helpers import snapshot
from vlm_helpers import RecordedRequest, Scripted, ScriptedOpenAIServer


@pytest.fixture(scope="module")
def minilm() -> MiniLMEmbedder:
    return MiniLMEmbedder()


def test_minilm_is_local_semantic_and_unit(minilm: MiniLMEmbedder, monkeypatch) -> None:
    def no_network(*args, **kwargs):
        raise AssertionError("the local embedder tried to open a network connection")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    v = minilm.embed(["duck toy", "toy duck", "left box", "a kitten rests on a rug", "a cat sits on the mat"])
    assert v.shape == (5, 384) and v.dtype == np.float32
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)
    assert v[0] @ v[1] > 0.9 > v[0] @ v[2]
    assert v[3] @ v[4] > 0.5  # a paraphrase the hashing double cannot see
    assert np.allclose(minilm.embed(["duck toy"])[0], v[0], atol=1e-5)  # batch padding does not change a vector
    assert minilm.embed([]).shape == (0, 384)


def test_minilm_refuses_an_unverified_model(tmp_path) -> None:
    bogus = tmp_path / "model.onnx"
    bogus.write_bytes(b"not the pinned model")
    with pytest.raises(EmbeddingError, match="sha256 mismatch"):
        MiniLMEmbedder(model_path=bogus).embed(["x"])


def test_fuzzy_tags_with_the_real_model(minilm: MiniLMEmbedder) -> None:
    """The prototype's self-match bug, against the real model: a term that is not a tag must
    find the stored tag it means, and a term that means nothing stored must find no tag."""
    with ContextualMemory.open(backend="ephemeral", embedder=minilm) as mem:
        duck = mem.create(["toy_duck"], "on spot 2 at the start")
        mem.create(["left box"], "holds a red block")
        mem.create(["recipe card"], "two tomatoes per serving")
        hits = mem.search("duck toy")
        assert hits[0].record.id == duck and hits[0].match == "fuzzy_tag" and 0.75 <= hits[0].score < 0.99
        assert [h for h in mem.search("quantum") if h.match != "text"] == []
        assert "quantum" not in mem._tag_vecs and "duck toy" not in mem._tag_vecs
        # an exact tag suppresses fuzzy matching: MiniLM puts "left box" 0.91 from "right box"
        mem.create(["right box"], "holds a blue ball")
        first = mem.search("left box")[0]
        assert first.match == "exact_tag" and first.record.tags == ["left box"]
        assert all(h.match != "fuzzy_tag" for h in mem.search("left box"))


def test_hashing_double_raises_on_empty_text() -> None:
    with pytest.raises(EmbeddingError, match="zero vector"):
        HashingEmbedder().embed(["fine", "!!!"])
    with pytest.raises(TypeError):
        HashingEmbedder().embed("a string, not a list")  # type: ignore[arg-type]


def test_make_embedder_defaults_to_local() -> None:
    assert isinstance(make_embedder(None), MiniLMEmbedder)
    assert isinstance(make_embedder(EndpointConfig(url=None)), MiniLMEmbedder)
    assert isinstance(make_embedder(EndpointConfig(url="http://127.0.0.1:1/v1")), OpenAIEmbedder)


# -- OpenAI-compatible endpoint ------------------------------------------------------------


def embeddings_responder(dim: int = 64):
    double = HashingEmbedder(dim)

    def respond(req: RecordedRequest) -> Scripted:
        body = req.json
        vecs = double.embed(body["input"])
        data = [{"object": "embedding", "index": i, "embedding": v.tolist()} for i, v in enumerate(vecs)]
        return Scripted(body={"object": "list", "data": data[::-1], "model": body["model"]})  # any order

    return respond


def cfg_for(url: str, **kw) -> EndpointConfig:
    return EndpointConfig(url=url, model="text-embedding-3-small", backoff_s=0.0, backoff_max_s=0.0,
                          timeout_s=5, connect_timeout_s=1, **kw)


def test_openai_embedder_roundtrip_and_retry() -> None:
    with ScriptedOpenAIServer(responder=embeddings_responder()) as srv:
        srv.enqueue(status=503, body={"error": {"message": "loading"}}, path="/v1/embeddings")
        emb = OpenAIEmbedder(cfg_for(srv.url))
        v = emb.embed(["left box", "red block"])
        assert v.shape == (2, 64) and emb.dim == 64 and emb.attempts == 2
        assert np.allclose(v, HashingEmbedder(64).embed(["left box", "red block"]), atol=1e-6)  # by index
        body = srv.requests[-1].json
        assert body["model"] == "text-embedding-3-small" and body["input"] == ["left box", "red block"]
        assert asyncio.run(emb.aembed(["x"])).shape == (1, 64)

        async def on_loop() -> None:
            emb.embed(["x"])

        with pytest.raises(RuntimeError, match="to_thread"):
            asyncio.run(on_loop())


@pytest.mark.parametrize("answer, match", [
    ({"object": "list", "data": [{"index": 0, "embedding": [0.0, 0.0, 0.0]}]}, "zero vector"),
    ({"object": "list", "data": []}, "expected 1 items"),
    ({"object": "list", "data": [{"index": 0, "embedding": "not base64!"}]}, "malformed"),
    ({"object": "list", "data": [{"index": 0, "embedding": [1.0, float("nan")]}]}, None),
])
def test_openai_embedder_bad_answers_raise(answer, match) -> None:
    with ScriptedOpenAIServer() as srv:
        srv.enqueue(body=answer, path="/v1/embeddings")
        with pytest.raises(EmbeddingError, match=match):
            OpenAIEmbedder(cfg_for(srv.url, max_retries=0)).embed(["x"])


def test_openai_embedder_base64_and_http_errors() -> None:
    vec = np.array([3.0, 4.0], dtype="<f4")
    with ScriptedOpenAIServer() as srv:
        srv.enqueue(body={"data": [{"index": 0, "embedding": base64.b64encode(vec.tobytes()).decode()}]},
                    path="/v1/embeddings")
        assert np.allclose(OpenAIEmbedder(cfg_for(srv.url)).embed(["x"]), [[0.6, 0.8]])
        srv.enqueue(status=400, body={"error": {"message": "bad model"}}, path="/v1/embeddings")
        with pytest.raises(EmbeddingError, match="HTTP 400"):
            OpenAIEmbedder(cfg_for(srv.url)).embed(["x"])
        assert len(srv.requests) == 2  # a 4xx is not retried
    with pytest.raises(EmbeddingError, match="cannot reach"):
        OpenAIEmbedder(cfg_for(srv.url, max_retries=1)).embed(["x"])  # the server is gone


def test_memory_over_an_endpoint_survives_its_outage() -> None:
    with ScriptedOpenAIServer(responder=embeddings_responder()) as srv:
        emb = OpenAIEmbedder(cfg_for(srv.url, max_retries=1))
        with ContextualMemory.open(backend="numpy", embedder=emb) as mem:
            a = mem.create(["left box"], "holds a red block")
            before = snapshot(mem)
            srv.enqueue(status=500, body="boom", path="/v1/embeddings", times=4)
            with pytest.raises(EmbeddingError, match="HTTP 500"):
                mem.update(a, text="holds a green cube")
            with pytest.raises(EmbeddingError):
                mem.query("something new")
            assert snapshot(mem) == before
            assert mem.query("left box")[0].id == a
