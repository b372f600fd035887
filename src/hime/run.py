"""`python -m hime.run`: one episode, composed from the command line.

This is only one composition of the library's parts (a research script can build an `Agent`
itself; see examples/). With no endpoint given it starts the stand-in VLM server on 127.0.0.1
and talks to it over HTTP, exactly as it would to vLLM. Exit codes: 0 when the episode ran
(whatever its score), 2 on bad arguments or configuration, 1 on a fault.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hime.agent import Agent, EpisodeHooks, NoHooks
from hime.clock import SimClock, WallClock
from hime.config import AgentConfig, ConfigError, EndpointConfig
from hime.errors import HimeError, VLMError
from hime.schema import EpisodeSummary, PlanList
from hime.trace import default_run_dir
from hime.vlm.prompts import TaskPrompt

log = logging.getLogger("hime.run")

TASKS = ("counting", "object_search", "rearrangement")
ROBOTS = ("sim", "sim-dxl", "widowx")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m hime.run", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", choices=TASKS, help="the task family (required unless --resume)")
    p.add_argument("--method", default=None, help="a preset of hime.config.METHODS (default hime)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="run directory (default runs/<utc>-<task>-<method>)")
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--realtime", action="store_true", help="the simulator on the wall clock at 10 Hz")
    p.add_argument("--robot", choices=ROBOTS, default="sim")
    p.add_argument("--port", default=None, help="serial device of the WidowX (with --robot widowx)")
    p.add_argument("--policy", default="scripted", help="scripted | lerobot:PATH | openpi:HOST:PORT")
    p.add_argument("--planner-url"), p.add_argument("--planner-model")
    p.add_argument("--sentry-url"), p.add_argument("--sentry-model")
    p.add_argument("--embed-url"), p.add_argument("--embed-model")
    p.add_argument("--record", type=Path, default=None, help="write the episode as a LeRobotDataset here")
    p.add_argument("--config", type=Path, default=None, help="a TOML file of AgentConfig fields")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override one AgentConfig field (JSON value), e.g. --set sentry_window=4")
    p.add_argument("--resume", type=Path, default=None, help="continue an interrupted run directory")
    p.add_argument("--rounds", type=int, default=1,
                   help="simulator: run the task K times in a row (new layouts) with one shared memory")
    p.add_argument("--grasp-failure-rate", type=float, default=0.1, help="simulator: share of grasps that slip")
    p.add_argument("--sentry-miss-rate", type=float, default=0.3, help="stand-in: share of completions missed")
    p.add_argument("--memory-backend", default=None, choices=("chroma", "server", "numpy", "ephemeral", "http"),
                   help="chroma (in process; the simulator's default), server (chroma in its own process: the "
                        "wall clock's default, its writes never stall the control loop), http (--memory-url), "
                        "numpy, ephemeral")
    p.add_argument("--memory-url", default=None, help="HOST:PORT of a shared `chroma run` (with --memory-backend http)")
    p.add_argument("--no-live", action="store_true", help="no live terminal view")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _overrides(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set takes FIELD=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            out[key.strip()] = raw
    return out


def make_config(args: argparse.Namespace, method: str) -> AgentConfig:
    overrides = _overrides(args.set)
    if args.max_steps is not None:
        overrides["max_steps"] = args.max_steps
    cfg = (AgentConfig.from_toml(args.config, method=method, **overrides) if args.config
           else AgentConfig.preset(method, **overrides))
    updates: dict[str, Any] = {}
    for role in ("planner", "sentry", "embed"):
        url, model = getattr(args, f"{role}_url"), getattr(args, f"{role}_model")
        base: EndpointConfig | None = getattr(cfg, role)
        if url is None and model is None:
            continue
        base = base or EndpointConfig(api_key_env=("HIME_EMBED_API_KEY", "OPENAI_API_KEY"),
                                      model="text-embedding-3-small")
        updates[role] = base.model_copy(update={k: v for k, v in (("url", url), ("model", model)) if v})
    if "planner" in updates and "sentry" not in updates and cfg.sentry.url is None:
        # one real endpoint given: the Sentry asks it too rather than the stand-in
        updates["sentry"] = cfg.sentry.model_copy(update={"url": updates["planner"].url,
                                                          "model": updates["planner"].model})
    return cfg.model_copy(update=updates) if updates else cfg


# --- parts ---------------------------------------------------------------------------------------

class _Episode:
    """What one run needs besides the agent: robot, policy, prompts, hooks, and their cleanup."""

    def __init__(self) -> None:
        self.stack = contextlib.ExitStack()
        self.robot: Any = None
        self.policy: Any = None
        self.task: TaskPrompt | None = None
        self.hooks: EpisodeHooks = NoHooks()


def build_episode(args: argparse.Namespace, task_name: str, seed: int) -> _Episode:
    ep = _Episode()
    if args.robot in ("sim", "sim-dxl"):
        from hime.sim.harness import SimEpisode

        sim = SimEpisode(task_name, seed, grasp_failure_rate=args.grasp_failure_rate)
        ep.stack.callback(sim.close)
        ep.hooks = sim  # type: ignore[assignment]
        ep.task = TaskPrompt(instruction=sim.instruction, sentry_criteria=sim.sentry_criteria,
                             tag_examples=sim.tag_examples)
        ep.robot = sim.robot
        if args.robot == "sim-dxl":
            from hime.robots.sim_dxl import SimDxlRobot

            ep.robot = SimDxlRobot(sim.robot)
            ep.stack.callback(ep.robot.close)
        scripted = sim.policy
    else:
        if not args.port:
            raise ConfigError("--robot widowx needs --port (e.g. /dev/ttyDXL)")
        from hime.robots.widowx import WidowX, WidowXConfig
        from hime.sim.tasks import make_task

        spec = make_task(task_name, seed)
        ep.task = TaskPrompt(instruction=spec.instruction, sentry_criteria=spec.sentry_criteria,
                             tag_examples=spec.tag_examples)
        ep.robot = WidowX(WidowXConfig(port=args.port))
        scripted = None
    ep.policy = make_policy(args.policy, scripted)
    return ep


def make_policy(spec: str, scripted: Any) -> Any:
    kind, _, rest = spec.partition(":")
    if kind == "scripted":
        if scripted is None:
            raise ConfigError("the scripted policy drives the simulator only; pass --policy lerobot:PATH or openpi:HOST:PORT")
        return scripted
    if kind == "lerobot" and rest:
        from hime.policies.lerobot import LeRobotPolicy

        return LeRobotPolicy.from_pretrained(rest)
    if kind == "openpi" and rest:
        from hime.policies.openpi import OpenPIPolicy

        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit():
            raise ConfigError(f"--policy openpi:HOST:PORT, got {spec!r}")
        return OpenPIPolicy(host, int(port))
    raise ConfigError(f"unknown --policy {spec!r} (scripted | lerobot:PATH | openpi:HOST:PORT)")


@contextlib.contextmanager
def standin_if_needed(cfg: AgentConfig, args: argparse.Namespace, seed: int) -> Iterator[AgentConfig]:
    """Start the stand-in VLM server for every role that has no endpoint, and point the role at it."""
    roles = [r for r in ("planner", "sentry") if getattr(cfg, r).url is None]
    if not roles or (cfg.planner_kind == "oracle" and "sentry" not in roles):
        yield cfg
        return
    from hime.sim.vlm_server import start_standin

    server = start_standin("127.0.0.1", 0, seed=seed, sentry_miss_rate=args.sentry_miss_rate)
    try:
        updates = {r: getattr(cfg, r).model_copy(update={"url": server.url}) for r in roles}
        yield cfg.model_copy(update=updates)
    finally:
        server.close()


async def run_episode(args: argparse.Namespace) -> EpisodeSummary:
    resume = _read_resume(args.resume) if args.resume else None
    task_name = resume["task"] if resume else args.task
    method = resume["method"] if resume else (args.method or "hime")
    seed = resume["seed"] if resume else args.seed
    if task_name is None:
        raise ConfigError("--task is required (or --resume RUN_DIR)")
    if args.rounds < 1 or (args.rounds > 1 and (resume or args.robot == "widowx")):
        raise ConfigError("--rounds K needs K >= 1, the simulator, and no --resume")
    cfg = make_config(args, method)
    run_dir = args.resume or args.out or default_run_dir(task_name, method)
    run_dir.mkdir(parents=True, exist_ok=True)

    from hime.vlm.client import OpenAIClient

    summaries: list[EpisodeSummary] = []
    with contextlib.ExitStack() as stack:
        cfg = stack.enter_context(standin_if_needed(cfg, args, seed))
        planner = OpenAIClient(cfg.planner, name="planner") if cfg.planner_kind != "oracle" else None
        sentry = OpenAIClient(cfg.sentry, name="sentry") if cfg.sentry_enabled else None
        try:
            for client in (planner, sentry):
                if client is not None:
                    await client.probe()
            memory = open_memory(cfg, run_dir, args) if cfg.uses_contextual_memory else None
            if memory is not None:
                stack.callback(memory.close)
            for r in range(args.rounds):
                # rounds share the run directory and the memory: the scalability analysis measures
                # how memory grows and whether progress holds as rounds accumulate
                summaries.append(await _run_round(args, cfg, run_dir, task_name, seed + ROUND_SEED_STRIDE * r,
                                                  planner, sentry, memory, resume if r == 0 else None,
                                                  announce=NEW_ROUND_MESSAGE if r > 0 else None))
                if summaries[-1].terminated in ("fault", "interrupted"):
                    break
        finally:
            for client in (planner, sentry):
                if client is not None:
                    await client.aclose()
    summary = summaries[0] if len(summaries) == 1 else merge_rounds(summaries, seed)
    if len(summaries) > 1:
        (run_dir / "summary.json").write_text(summary.model_dump_json(indent=2))
    _write_report(run_dir)
    return summary


ROUND_SEED_STRIDE = 1000
"""Round r of a multi-round run uses the world of seed + r * ROUND_SEED_STRIDE (a new layout)."""
NEW_ROUND_MESSAGE = "A new round starts: I have changed what is in the boxes and on the table."
"""As in the paper's multi-round Object Search, the contents change at each round's start."""


async def _run_round(args: argparse.Namespace, cfg: AgentConfig, run_dir: Path, task_name: str, seed: int,
                     planner: Any, sentry: Any, memory: Any, resume: dict[str, Any] | None, *,
                     announce: str | None = None) -> EpisodeSummary:
    ep = build_episode(args, task_name, seed)
    with ep.stack:
        clock = WallClock() if (args.realtime or args.robot != "sim") else SimClock()
        agent = Agent(cfg, ep.robot, ep.policy, ep.task, planner, sentry, memory=memory, clock=clock,  # type: ignore[arg-type]
                      run_dir=run_dir, hooks=ep.hooks, task_name=task_name, seed=seed,
                      start_step=resume["step"] if resume else 0,
                      start_plan=PlanList.model_validate(resume["plan"]) if resume else None)
        if resume:
            for text in resume.get("user_messages", []):
                agent.procedural.tell(text)
            agent.procedural.unread = 0
        if announce:
            agent.tell(announce)  # traced, and read by the round's first Planner turn
        recorder = await _recorder(args, agent)
        try:
            with _live(agent, args) as update, _stdin_to(agent):
                agent.on_update = update
                summary = await agent.run()
            if recorder is not None:
                if summary.terminated == "fault":
                    await recorder.discard_episode()
                else:
                    await recorder.save_episode()
        finally:
            if recorder is not None:
                await recorder.aclose()  # finalize: without it the dataset is unreadable
    return summary


def merge_rounds(rounds: list[EpisodeSummary], seed: int) -> EpisodeSummary:
    """One summary for a multi-round run: counts add up, memory size is the last round's."""
    first, last = rounds[0], rounds[-1]
    total = sum(r.subtasks_total for r in rounds)
    done = sum(r.subtasks_done for r in rounds)
    requests = sum(r.planner_requests for r in rounds)
    hits = [r.memory_hit_rate for r in rounds if r.memory_hit_rate is not None]
    faults: dict[str, int] = {}
    for r in rounds:
        for k, v in r.faults.items():
            faults[k] = faults.get(k, 0) + v
    return EpisodeSummary(
        task=first.task, method=first.method, seed=seed, steps=sum(r.steps for r in rounds),
        subtasks_total=total, subtasks_done=done, task_progress=done / total if total else 0.0,
        planner_requests=requests, planner_invocations=sum(r.planner_invocations for r in rounds),
        api_calls_per_subtask=requests / total if total else 0.0,
        sentry_requests=sum(r.sentry_requests for r in rounds),
        memory_hit_rate=sum(hits) / len(hits) if hits else None, memory_size=last.memory_size,
        wall_s=round(sum(r.wall_s for r in rounds), 3),
        control_lateness_p50_ms=max(r.control_lateness_p50_ms for r in rounds),
        control_lateness_p99_ms=max(r.control_lateness_p99_ms for r in rounds),
        control_missed_ticks=sum(r.control_missed_ticks for r in rounds), terminated=last.terminated,
        faults=faults)


def open_memory(cfg: AgentConfig, run_dir: Path, args: argparse.Namespace) -> Any:
    from hime.memory.contextual import ContextualMemory
    from hime.memory.embedders import make_embedder

    policy = cfg.memory if cfg.memory in ("active", "append_only", "fifo", "limited_active") else "active"
    backend = args.memory_backend or ("chroma" if args.robot == "sim" and not args.realtime else "server")
    host = port = None
    if backend == "http":
        host, _, port_s = (args.memory_url or "").rpartition(":")
        if not host or not port_s.isdigit():
            raise ConfigError("--memory-backend http needs --memory-url HOST:PORT of a `chroma run` server")
        port = int(port_s)
    try:
        return ContextualMemory.open(run_dir / "memory", backend=backend, embedder=make_embedder(cfg.embed),
                                     policy=policy, budget=cfg.memory_budget, images_dir=run_dir / "frames",
                                     host=host, port=port)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc


async def _recorder(args: argparse.Namespace, agent: Agent) -> Any:
    """`--record DIR`: every acted tick goes to a LeRobotDataset, written off the event loop."""
    if args.record is None:
        return None
    from hime.record import BackgroundRecorder, EpisodeRecorder

    recorder = BackgroundRecorder(await asyncio.to_thread(EpisodeRecorder, args.record, fps=round(agent.config.control_hz)))
    agent.tick_listeners.append(recorder.add)
    return recorder


def _read_resume(run_dir: Path) -> dict[str, Any]:
    path = run_dir / "state.json"
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"cannot resume {run_dir}: no readable state.json ({exc})") from exc


def _write_report(run_dir: Path) -> None:
    try:
        from hime.eval.report import write_report_html

        write_report_html(run_dir)
    except Exception as exc:  # the episode's data is written; a report failure must not hide it
        log.warning("report.html not written: %s", exc)


# --- terminal ----------------------------------------------------------------------------------

@contextlib.contextmanager
def _live(agent: Agent, args: argparse.Namespace) -> Iterator[Any]:
    """A live view (rich) of step, current subtask, plan and memory size, when stdout is a terminal."""
    if args.no_live or not sys.stdout.isatty():
        yield None
        return
    from hime.live import LiveView

    with LiveView(agent) as view:
        yield view.update


@contextlib.contextmanager
def _stdin_to(agent: Agent) -> Iterator[None]:
    """Lines typed during an episode become `agent.tell(...)` when stdin is a terminal."""
    if not sys.stdin.isatty():
        yield
        return
    loop = asyncio.get_running_loop()

    def on_line() -> None:
        line = sys.stdin.readline()
        if line.strip():
            agent.tell(line)

    loop.add_reader(sys.stdin.fileno(), on_line)
    try:
        yield
    finally:
        loop.remove_reader(sys.stdin.fileno())


def print_summary(summary: EpisodeSummary, run_dir: Path | None) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"HiMe episode: {summary.task} / {summary.method} / seed {summary.seed}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in summary.model_dump().items():
        table.add_row(key, f"{value:.3f}" if isinstance(value, float) else str(value))
    console = Console()
    console.print(table)
    if run_dir is not None:
        console.print(f"run directory: {run_dir}")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if args.out is None and args.resume is None and args.task:
        args.out = default_run_dir(args.task, args.method or "hime")
    try:
        summary = asyncio.run(run_episode(args))
    except ConfigError as exc:
        print(f"hime.run: configuration error: {exc}", file=sys.stderr)
        return 2
    except VLMError as exc:
        print(f"hime.run: endpoint error: {exc}", file=sys.stderr)
        return 1
    except HimeError as exc:
        print(f"hime.run: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hime.run: interrupted", file=sys.stderr)
        return 1
    print_summary(summary, args.resume or args.out)
    return 1 if summary.terminated == "fault" else 0


if __name__ == "__main__":
    sys.exit(main())
