"""The runtime end to end against a real HTTP server with scripted replies, on the virtual clock."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from hime import Agent, AgentConfig, SimClock, TaskPrompt
from hime.memory.contextual import ContextualMemory
from hime.memory.embedders import HashingEmbedder
from hime.trace import read_trace
from hime.vlm.client import OpenAIClient
from runtime_helpers import Brain, ConstantPolicy, TinyArm, user_text
from vlm_helpers import ScriptedOpenAIServer

TASK = TaskPrompt(instruction="Inspect the left box, then reset.", sentry_criteria="Inspect: done when ...")

TURN1 = """<summary>I need what I know about the left box.</summary>
<memory_operations>
<operation><type>QUERY</type><query>left_box</query><reason>contents</reason></operation>
</memory_operations>
<plan_list></plan_list>"""


def turn2_first(_: object) -> str:
    return """<summary>Start by inspecting.</summary>
<memory_operations>
<operation><type>CREATE</type><tags>left_box, task</tags><text>the left box must be inspected</text>
<image_path>1</image_path><reason>note</reason></operation>
<operation><type>UPDATE</type><id>99</id><text>a record that does not exist</text><reason>bad id</reason></operation>
<operation><type>CREATE</type><tags>frame</tags><text>out of range image</text><image_path>42</image_path>
<reason>bad index</reason></operation>
</memory_operations>
<plan_list>
[current] inspect left box
[pending] reset
</plan_list>"""


def turn2_after_done(_: object) -> str:
    return """<summary>Inspection done.</summary>
<memory_operations></memory_operations>
<plan_list>
[done] inspect left box
[current] reset
</plan_list>"""


def turn2_complete(_: object) -> str:
    return """<summary>All done.</summary><memory_operations></memory_operations>
<plan_list>[done] inspect left box
[done] reset</plan_list>"""


def make_agent(srv: ScriptedOpenAIServer, tmp_path: Path, cfg: AgentConfig, arm: TinyArm | None = None,
               memory: ContextualMemory | None = None) -> Agent:
    ep = cfg.planner.model_copy(update={"url": srv.url, "model": "test-model", "backoff_s": 0.001,
                                         "max_retries": 1})
    es = cfg.sentry.model_copy(update={"url": srv.url, "model": "test-model", "backoff_s": 0.001,
                                        "max_retries": 1})
    cfg = cfg.model_copy(update={"planner": ep, "sentry": es})
    if memory is None:
        memory = ContextualMemory.open(None, backend="numpy", embedder=HashingEmbedder())
    return Agent(cfg, arm or TinyArm(), ConstantPolicy(), TASK, OpenAIClient(ep, name="planner"),
                 OpenAIClient(es, name="sentry"), memory=memory, clock=SimClock(), run_dir=tmp_path / "run")


async def test_two_turn_flow_sentry_trigger_and_batch_validation(tmp_path: Path) -> None:
    turn2_replies = iter([turn2_first, turn2_after_done, turn2_complete])
    sentry_calls = {"n": 0}

    def sentry(_: object) -> str:
        sentry_calls["n"] += 1
        return "<status>done</status>" if sentry_calls["n"] in (3, 6) else "<status>not_done</status>"

    brain = Brain(sentry=sentry, turn1=lambda r: TURN1, turn2=lambda r: next(turn2_replies)(r))
    with ScriptedOpenAIServer(responder=brain) as srv:
        agent = make_agent(srv, tmp_path, AgentConfig.preset("hime", max_steps=400))
        summary = await agent.run()

    assert summary.terminated == "plan_complete"
    assert summary.planner_invocations == 3 and summary.planner_requests == 6
    # the 3rd and 6th Sentry checks (every 10 steps, each costing its charged latency) said done
    assert 60 <= summary.steps <= 100
    verdicts = [e for e in read_trace(tmp_path / "run") if e["event"] == "sentry_verdict"]
    assert [v["done"] for v in verdicts].count(True) == 2 and len(verdicts) == 6
    # batch validation: the valid CREATE was applied with its frame; the two bad ops were rejected
    recs = agent.memory.records()  # type: ignore[union-attr]
    assert [r.text for r in recs] == ["the left box must be inspected"]
    assert recs[0].image is not None and Path(recs[0].image).exists()
    events = read_trace(tmp_path / "run")
    rejected = [e for e in events if e["event"] == "memory_op_rejected"]
    assert {e["op"] for e in rejected} == {"UPDATE", "CREATE"} and len(rejected) == 2
    assert [e["op"] for e in events if e["event"] == "memory_op"] == ["CREATE"]
    # turn 2 carried turn 1's query results; the Sentry saw only the current subtask
    turn2_reqs = [r for r in srv.chat_requests() if "TURN 2" in user_text(r)]
    assert turn2_reqs and "left_box" in user_text(turn2_reqs[-1])
    sentry_req = next(r for r in srv.chat_requests() if "EXECUTION OBSERVER" in user_text(r))
    assert "[pending]" not in user_text(sentry_req).split("CURRENT SUBTASK:")[-1]
    # the policy was conditioned on each current subtask in turn
    assert agent.policy.tasks[0] == "inspect left box" and agent.policy.tasks[-1] == "reset"  # type: ignore[attr-defined]
    assert agent.robot.safe_calls == 1  # type: ignore[attr-defined]
    saved = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert saved["terminated"] == "plan_complete" and saved["planner_requests"] == 6


async def test_protocol_error_is_reasked_once_then_old_plan_kept(tmp_path: Path) -> None:
    replies = iter(["<plan_list>\n[current] inspect left box\n", "I think we are done!",  # truncated, prose
                    ])

    def turn2(_: object) -> str:
        return next(replies, "nothing")

    brain = Brain(turn1=lambda r: TURN1, turn2=turn2)
    with ScriptedOpenAIServer(responder=brain) as srv:
        agent = make_agent(srv, tmp_path, AgentConfig.preset("hime", max_steps=30))
        summary = await agent.run()
    # no plan ever: the agent held still, never claimed completion, and stopped with a fault
    assert summary.terminated == "fault"
    assert summary.steps == 0 and agent.plan.items == []
    assert summary.faults.get("planner_protocol", 0) >= 2
    assert summary.faults.get("no_plan") == 1


async def test_dead_endpoint_keeps_executing_the_old_plan(tmp_path: Path) -> None:
    calls = {"n": 0}

    def turn2(_: object) -> str:
        calls["n"] += 1
        return turn2_first(None)

    brain = Brain(turn1=lambda r: TURN1, turn2=turn2, sentry=lambda r: "<status>done</status>")
    memory = ContextualMemory.open(None, backend="numpy", embedder=HashingEmbedder())
    srv = ScriptedOpenAIServer(responder=brain).start()
    agent = make_agent(srv, tmp_path, AgentConfig.preset("hime", max_steps=120), memory=memory)

    def kill_server_once_planned(a: Agent) -> None:
        if a.plan.current is not None and srv is not None and not getattr(srv, "_stopped", False):
            srv._stopped = True  # type: ignore[attr-defined]
            srv.stop()

    agent.on_update = kill_server_once_planned
    summary = await agent.run()
    assert summary.terminated == "max_steps" and summary.steps == 120
    assert summary.faults.get("sentry_endpoint", 0) + summary.faults.get("planner_endpoint", 0) >= 1
    assert agent.procedural.current_text == "inspect left box"


async def test_virtual_timing_and_hold_while_planning(tmp_path: Path) -> None:
    brain = Brain(turn1=lambda r: TURN1, turn2=turn2_first)
    memory = ContextualMemory.open(None, backend="numpy", embedder=HashingEmbedder())
    with ScriptedOpenAIServer(responder=brain) as srv:
        cfg = AgentConfig.preset("hime", max_steps=50)
        agent = make_agent(srv, tmp_path, cfg, memory=memory)
        summary = await agent.run()
    lat = agent.config.planner_latency.seconds(900, 120, 1) + agent.config.planner_latency.seconds(900, 120, 0)
    # the first plan costs two charged Planner turns before the first tick, then 50 ticks at 10 Hz
    assert summary.steps == 50
    assert agent.clock.now() == pytest.approx(lat + 49 * 0.1, abs=0.2)
    assert summary.control_missed_ticks == 0


async def test_cancellation_leaves_robot_safe(tmp_path: Path) -> None:
    brain = Brain(turn1=lambda r: TURN1, turn2=turn2_first)
    arm = TinyArm(observe_s=0.002)
    with ScriptedOpenAIServer(responder=brain) as srv:
        agent = make_agent(srv, tmp_path, AgentConfig.preset("hime", max_steps=100000), arm=arm)
        task = asyncio.create_task(agent.run())
        while len(arm.acts) < 20:
            await asyncio.sleep(0.01)
        task.cancel()
        summary = await task
    assert summary.terminated == "interrupted"
    assert arm.safe_calls == 1 and not arm.connected
    assert "MainThread" not in arm.threads  # observe ran in worker threads, never on the loop


async def test_robot_fault_stops_with_fault_and_safe(tmp_path: Path) -> None:
    brain = Brain(turn1=lambda r: TURN1, turn2=turn2_first)
    arm = TinyArm(fail_at=15)
    with ScriptedOpenAIServer(responder=brain) as srv:
        agent = make_agent(srv, tmp_path, AgentConfig.preset("hime", max_steps=500), arm=arm)
        summary = await agent.run()
    assert summary.terminated == "fault" and summary.faults["robot"] == 1
    assert arm.safe_calls == 1


async def test_user_message_triggers_planner_and_reaches_prompt(tmp_path: Path) -> None:
    brain = Brain(turn1=lambda r: TURN1, turn2=turn2_first)
    with ScriptedOpenAIServer(responder=brain) as srv:
        agent = make_agent(srv, tmp_path, AgentConfig.preset("hime", max_steps=60))

        def speak(a: Agent) -> None:
            if a.step == 20 and not a.procedural.user_messages:
                a.tell("I just put a red block into the left box.")

        agent.on_update = speak
        summary = await agent.run()
        turn1_texts = [user_text(r) for r in srv.chat_requests() if "TURN 1" in user_text(r)]
    assert summary.planner_invocations == 2
    assert "red block into the left box" in turn1_texts[-1]
    assert "red block" not in turn1_texts[0]


class BrokenPolicy:
    def reset(self) -> None:
        pass

    def infer(self, obs, task):  # type: ignore[no-untyped-def]
        raise RuntimeError("CUDA out of memory")


async def test_a_policy_that_keeps_failing_ends_the_episode_safely(tmp_path: Path) -> None:
    brain = Brain(turn1=lambda r: TURN1, turn2=turn2_first)
    arm = TinyArm()
    with ScriptedOpenAIServer(responder=brain) as srv:
        agent = make_agent(srv, tmp_path, AgentConfig.preset("hime", max_steps=500), arm=arm)
        agent.scheduler.policy = BrokenPolicy()  # type: ignore[assignment]
        summary = await agent.run()
    assert summary.terminated == "fault" and summary.faults["policy"] == 20
    assert arm.acts == [] and arm.safe_calls == 1
