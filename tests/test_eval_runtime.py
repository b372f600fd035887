"""The harness on a trace the real runtime wrote (scripted VLM replies over loopback HTTP).

The hand-made traces of the other eval tests follow the runtime's format as read from its code;
this test keeps the two honest: if the runtime's events change, the metrics recomputed from its
trace stop agreeing with the summary it wrote.
"""

from __future__ import annotations

from pathlib import Path

from hime import Agent, AgentConfig, SimClock, TaskPrompt
from hime.eval.metrics import planner_calls, read_summary, read_trace, trace_metrics
from hime.eval.report import write_report_html
from hime.memory.contextual import ContextualMemory
from hime.memory.embedders import HashingEmbedder
from hime.vlm.client import OpenAIClient
from runtime_helpers import Brain, ConstantPolicy, TinyArm
from vlm_helpers import ScriptedOpenAIServer

TURN1 = ("<summary>What do I know?</summary><memory_operations><operation><type>QUERY</type>"
         "<query>left box</query><reason>contents</reason></operation></memory_operations><plan_list></plan_list>")
PLANS = iter([
    "<operation><type>CREATE</type><tags>left box</tags><text>the left box holds a red block</text>"
    "<image_path>1</image_path><reason>seen</reason></operation>",
    "", ""])
LINES = iter(["[current] inspect left box\n[pending] reset", "[done] inspect left box\n[current] reset",
              "[done] inspect left box\n[done] reset"])


def turn2(_: object) -> str:
    return (f"<summary>s</summary><memory_operations>{next(PLANS)}</memory_operations>"
            f"<plan_list>{next(LINES)}</plan_list>")


async def test_metrics_from_a_runtime_trace_agree_with_its_summary(tmp_path: Path) -> None:
    verdicts = iter([False, True, False, True] + [False] * 100)
    brain = Brain(sentry=lambda r: "<status>done</status>" if next(verdicts) else "<status>not_done</status>",
                  turn1=lambda r: TURN1, turn2=turn2)
    memory = ContextualMemory.open(tmp_path / "run" / "memory", backend="numpy", embedder=HashingEmbedder(),
                                   images_dir=tmp_path / "run" / "frames")
    cfg = AgentConfig.preset("hime", max_steps=300)
    with ScriptedOpenAIServer(responder=brain) as srv:
        ep = cfg.planner.model_copy(update={"url": srv.url, "model": "test-model", "max_retries": 1})
        es = cfg.sentry.model_copy(update={"url": srv.url, "model": "test-model", "max_retries": 1})
        cfg = cfg.model_copy(update={"planner": ep, "sentry": es})
        agent = Agent(cfg, TinyArm(), ConstantPolicy(),
                      TaskPrompt(instruction="Inspect the left box, then reset.", sentry_criteria="done when ..."),
                      OpenAIClient(ep, name="planner"), OpenAIClient(es, name="sentry"), memory=memory,
                      clock=SimClock(), run_dir=tmp_path / "run")
        await agent.run()
    memory.close()
    run = tmp_path / "run"
    summary = read_summary(run)
    assert summary is not None and summary.terminated == "plan_complete"
    events = read_trace(run)
    m = trace_metrics(events)
    assert m["planner_requests"] == summary.planner_requests == 6
    assert m["memory_size"] == summary.memory_size == 1
    assert m["sentry_requests"] == summary.sentry_requests
    calls = planner_calls(events)
    assert len(calls) == summary.planner_invocations == 3
    assert all(c.turns == 2 and c.endpoint == "test-model" and c.completion_tokens == 240 for c in calls)
    page = write_report_html(run).read_text()
    assert "inspect left box" in page and "the left box holds a red block" in page
    assert "<img src='frames/" in page  # the record's keyframe, by relative path
