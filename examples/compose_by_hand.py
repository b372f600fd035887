"""Compose HiMe's roles by hand, as a research script would, without `hime.run`.

It brings its own endpoints (or the stand-in server when none is given), its own task text and
Sentry criteria, and changes one design choice of the paper (a shorter Sentry window), then runs
one episode on the simulator and prints what memory ended up holding.

    python examples/compose_by_hand.py                       # stand-in VLM on 127.0.0.1
    HIME_PLANNER_API_KEY=... python examples/compose_by_hand.py --planner-url https://api.openai.com/v1 \
        --planner-model gpt-4o --sentry-url http://127.0.0.1:8000/v1 --sentry-model Qwen/Qwen2.5-VL-7B-Instruct
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import tempfile
from pathlib import Path

import hime
from hime.sim.harness import SimEpisode

MY_CRITERIA = """\
- Inspect: done when the wrist view (left half) looks straight into the place and shows its content
  (the black lining of a box, or the recipe card's coloured patches).
- Pick & place: done when the gripper has opened over the destination and the object is no longer
  in the gripper.
- Reset: done when the arm stands in its home pose above the table, gripper open and pointing down."""


async def main(args: argparse.Namespace) -> None:
    sim = SimEpisode("counting", seed=args.seed)
    with contextlib.ExitStack() as stack:
        stack.callback(sim.close)
        url = args.planner_url
        if url is None:  # no endpoint: the stand-in server, reached over HTTP like any other
            server = hime.start_standin("127.0.0.1", 0, seed=args.seed)
            stack.callback(server.close)
            url = server.url
        cfg = hime.AgentConfig.preset("hime", sentry_window=4, max_steps=args.max_steps)
        planner_ep = cfg.planner.model_copy(update={"url": url, "model": args.planner_model})
        sentry_ep = cfg.sentry.model_copy(update={"url": args.sentry_url or url,
                                                  "model": args.sentry_model or args.planner_model})
        cfg = cfg.model_copy(update={"planner": planner_ep, "sentry": sentry_ep})

        task = hime.TaskPrompt(instruction=sim.instruction, sentry_criteria=MY_CRITERIA,
                               tag_examples="tomato, cheese, bowl, recipe, servings, count")
        run_dir = Path(tempfile.mkdtemp(prefix="hime-example-"))
        memory = hime.ContextualMemory.open(run_dir / "memory", images_dir=run_dir / "frames")
        stack.callback(memory.close)
        async with hime.OpenAIClient(planner_ep, name="planner") as planner, \
                hime.OpenAIClient(sentry_ep, name="sentry") as sentry:
            await planner.probe()
            await sentry.probe()
            agent = hime.Agent(cfg, sim.robot, sim.policy, task, planner, sentry, memory=memory,
                               clock=hime.SimClock(), run_dir=run_dir, hooks=sim, task_name="counting",
                               seed=args.seed)
            summary = await agent.run()
        print(f"progress {summary.task_progress:.2f}, {summary.planner_requests} planner requests, "
              f"{summary.steps} steps, terminated: {summary.terminated}; run directory {run_dir}")
        for record in memory.records():
            print(f"  memory #{record.id} {record.tags}: {record.text}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=1500)
    ap.add_argument("--planner-url")
    ap.add_argument("--planner-model", default="hime-standin")
    ap.add_argument("--sentry-url")
    ap.add_argument("--sentry-model")
    asyncio.run(main(ap.parse_args()))
