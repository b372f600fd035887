"""Reports of a grid (results.csv, table.md, PNG plots, the analyses) and of one episode (report.html).

Everything here reads run directories only, so a report can be rebuilt at any time from a
finished or half-finished grid (`python -m hime.eval --report-only --out DIR`).
"""

from __future__ import annotations

import csv
import html
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # matplotlib costs seconds to import: only the grid plots need it
    from matplotlib.figure import Figure

from hime.eval.metrics import (
    TABLE_METRICS,
    Confusion,
    GroupStats,
    Interval,
    group_stats,
    latency_stats,
    mean_ci,
    planner_calls,
    read_summary,
    read_trace,
    sentry_confusion,
)
from hime.eval.runner import TrialSpec
from hime.schema import EpisodeSummary

Row = dict[str, Any]

METHOD_NAMES: dict[str, str] = {
    "transient": "Transient Memory",
    "transient_sentry": "Transient Memory w/ Sentry",
    "flat_memory": "Flat Memory",
    "hime_wo_sentry": "HiMe w/o Sentry",
    "hime": "HiMe (Ours)",
    "oracle": "Human High-level (oracle)",
    "only_text": "Only text",
    "only_image": "Only image",
    "no_management": "No Management",
    "fifo": "FIFO",
    "limited_active": "Limited Active",
}
TASK_NAMES = {"object_search": "Object Search", "counting": "Counting", "rearrangement": "Rearrangement"}
TASK_ORDER = ("object_search", "counting", "rearrangement")

MAIN_METHODS = ("transient", "transient_sentry", "flat_memory", "hime_wo_sentry", "hime", "oracle")
MODALITY_METHODS = ("only_text", "only_image", "hime")
MANAGEMENT_METHODS = ("fifo", "no_management", "limited_active", "hime")

ROW_KEYS: tuple[str, ...] = ("status", "task_label", "method_label", *EpisodeSummary.model_fields, "trial_dir",
                             "error")
PERCENT_METRICS = {"task_progress", "memory_hit_rate"}
METRIC_TITLES = {"task_progress": "Task progress", "api_calls_per_subtask": "API calls / subtask",
                 "memory_hit_rate": "Memory hit", "memory_size": "Memory size"}


# --------------------------------------------------------------------------------------------
# results.csv


def collect_rows(grid_dir: str | Path) -> list[Row]:
    """One row per trial directory under GRID/trials: the summary's keys, or status=failed."""
    grid_dir = Path(grid_dir)
    rows: list[Row] = []
    for spec_path in sorted((grid_dir / "trials").glob("*/*/seed*/spec.json")):
        trial_dir = spec_path.parent
        spec = TrialSpec.model_validate_json(spec_path.read_text())
        row: Row = {"task_label": spec.task_label, "method_label": spec.method_label,
                    "trial_dir": os.path.relpath(trial_dir, grid_dir)}
        summary = read_summary(trial_dir)
        if summary is not None:
            row |= {"status": "ok", **summary.model_dump(), "error": ""}
            row["faults"] = json.dumps(summary.faults, sort_keys=True)
        else:
            failure = _read_json(trial_dir / "failed.json")
            row |= {"status": "failed" if failure else "incomplete", "task": spec.task,
                    "method": spec.method, "seed": spec.seed,
                    "error": (failure or {}).get("reason", "no summary.json")}
        rows.append(row)
    rows.sort(key=lambda r: (_task_rank(r["task_label"]), _method_rank(r["method_label"]), int(r["seed"])))
    return rows


def write_results_csv(rows: Sequence[Row], path: str | Path) -> Path:
    path = Path(path)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(ROW_KEYS), extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in ROW_KEYS})
    return path


def read_results_csv(path: str | Path) -> list[Row]:
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _task_rank(task: str) -> tuple[int, str]:
    base = task.split("-")[0]
    return (TASK_ORDER.index(base) if base in TASK_ORDER else len(TASK_ORDER), task)


def _method_rank(method: str) -> tuple[int, str]:
    order = list(METHOD_NAMES)
    base = method.split("-")[0]
    return (order.index(base) if base in order else len(order), method)


# --------------------------------------------------------------------------------------------
# table.md


def format_interval(iv: Interval, metric: str) -> str:
    """`92% [88, 96]` for rates, `1.80 [1.52, 2.08]` for counts, `-` when undefined."""
    if iv.n == 0 or math.isnan(iv.mean):
        return "-"
    scale, fmt = (100.0, "{:.0f}") if metric in PERCENT_METRICS else (1.0, "{:.2f}")
    unit = "%" if metric in PERCENT_METRICS else ""
    text = fmt.format(iv.mean * scale) + unit
    if iv.n >= 2:
        text += f" [{fmt.format(iv.low * scale)}, {fmt.format(iv.high * scale)}]"
    return text


def pooled_by_method(rows: Sequence[Row], metrics: Sequence[str] = TABLE_METRICS) -> dict[str, GroupStats]:
    """Per method over all its tasks (the paper's "average" columns): trials pooled, so with equal
    trials per task the mean is the mean of the task means."""
    pooled = [{**r, "task_label": "average"} for r in rows]
    return {m: s for (_, m), s in group_stats(pooled, metrics).items()}


def table_markdown(rows: Sequence[Row], title: str = "Results") -> str:
    stats = group_stats(rows)
    tasks = sorted({t for t, _ in stats}, key=_task_rank)
    methods = sorted({m for _, m in stats}, key=_method_rank)
    header = ("| method | n | " + " | ".join(METRIC_TITLES[m] for m in TABLE_METRICS) + " |\n"
              "|---|---|" + "---|" * len(TABLE_METRICS) + "\n")
    parts = [f"# {title}\n",
             "Mean and 95% t-interval over trials (failed = trial crashed without a summary, not "
             "scored; an episode that ended in a fault is scored). Task progress and memory hit in %, API calls = Planner requests per "
             "ground-truth subtask, memory size = records at the end.\n"]
    sections = [(TASK_NAMES.get(t, t), {m: stats[(t, m)] for m in methods if (t, m) in stats}) for t in tasks]
    if len(tasks) > 1:
        sections.append(("Average over tasks (trials pooled)", pooled_by_method(rows)))
    for name, per_method in sections:
        parts.append(f"\n## {name}\n\n" + header)
        for method in methods:
            if method not in per_method:
                continue
            s = per_method[method]
            notes = [f"{s.faulted} ended in a fault"] * bool(s.faulted) + [f"+{s.failed} failed"] * bool(s.failed)
            n = f"{s.trials}" + (f" ({', '.join(notes)})" if notes else "")
            cells = " | ".join(format_interval(s.metrics[m], m) for m in TABLE_METRICS)
            parts.append(f"| {METHOD_NAMES.get(method, method)} | {n} | {cells} |\n")
    return "".join(parts)


# --------------------------------------------------------------------------------------------
# plots


def plot_grouped(
    rows: Sequence[Row], methods: Sequence[str], metric: str, title: str, path: str | Path,
    with_average: bool = True, min_methods: int = 2,
) -> Path | None:
    """Bars per task (and the average), one bar per method, 95% intervals as error bars.

    Returns None (and writes nothing) when fewer than `min_methods` of `methods` are in the grid:
    an ablation plot with only HiMe in it would look like a result and compare nothing.
    """
    stats = group_stats(rows, (metric,))
    present = [m for m in methods if any(k[1] == m for k in stats)]
    if len(present) < min_methods:
        return None
    tasks = sorted({t for t, _ in stats}, key=_task_rank)
    groups = [(TASK_NAMES.get(t, t), {m: stats.get((t, m)) for m in present}) for t in tasks]
    if with_average and len(tasks) > 1:
        groups.append(("Average", pooled_by_method(rows, (metric,))))
    scale = 100.0 if metric in PERCENT_METRICS else 1.0
    width = 0.8 / len(present)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(max(6.0, 1.6 * len(groups) + 0.5 * len(present)), 4.0))
    ax = fig.subplots()
    for j, method in enumerate(present):
        xs, ys, errs = [], [], []
        for i, (_, per_method) in enumerate(groups):
            s = per_method.get(method)
            if s is None or s.metrics[metric].n == 0:
                continue
            iv = s.metrics[metric]
            xs.append(i - 0.4 + width * (j + 0.5))
            ys.append(iv.mean * scale)
            errs.append((0.0, 0.0) if math.isnan(iv.low) else ((iv.mean - iv.low) * scale, (iv.high - iv.mean) * scale))
        yerr = [[e[0] for e in errs], [e[1] for e in errs]]
        ax.bar(xs, ys, width, yerr=yerr, capsize=2, error_kw={"elinewidth": 0.8, "ecolor": "#444"},
               label=METHOD_NAMES.get(method, method), color=method_color(method))
    ax.set_xticks(range(len(groups)), [g[0] for g in groups])
    ax.set_ylabel(METRIC_TITLES.get(metric, metric) + (" (%)" if scale == 100.0 else ""))
    if scale == 100.0:
        ax.set_ylim(0, 105)
    ax.set_title(title)
    ax.legend(fontsize=7, ncols=min(3, len(present)), loc="upper left", bbox_to_anchor=(0, -0.08))
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def wall_time_note(grid_dir: Path) -> str:
    """The grid's wall time from GRID/invocations.jsonl (one line per `hime.eval` invocation)."""
    path = grid_dir / "invocations.jsonl"
    if not path.exists():
        return ""
    runs = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    ran = sum(r["ran"] for r in runs)
    wall = sum(r["wall_s"] for r in runs)
    jobs = sorted({r["jobs"] for r in runs})
    per_trial = f", {wall / ran:.1f} s of grid time per trial" if ran else ""
    codes = sorted({str(r.get("code")) for r in runs if r.get("code")})
    code = f" Code: {', '.join(codes)}." if codes else ""
    return (f"\nWall time: {wall:.0f} s ({wall / 3600:.2f} h) for {ran} trials run over {len(runs)} "
            f"invocation(s), jobs {'/'.join(map(str, jobs))}{per_trial}.{code}\n")


def method_color(method: str) -> Any:
    """One colour per method across every plot, so HiMe is the same bar in each figure."""
    from matplotlib import colormaps

    rank, _ = _method_rank(method)
    return colormaps["tab10"](rank) if rank < 10 else ("#4d4d4d" if rank == 10 else "#b0b0b0")


def _save(fig: Figure, path: str | Path) -> Path:
    """Figures are built with the object API (no pyplot): no global backend switch in a library
    that a notebook or a GUI may import, and nothing to close."""
    path = Path(path)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    return path


def write_grid_report(grid_dir: str | Path) -> list[Path]:
    """results.csv, table.md and the paper's plots for the grid under GRID/trials."""
    grid_dir = Path(grid_dir)
    rows = collect_rows(grid_dir)
    written = [write_results_csv(rows, grid_dir / "results.csv")]
    (grid_dir / "table.md").write_text(table_markdown(rows) + wall_time_note(grid_dir))
    (grid_dir / "paper_comparison.md").write_text(
        "# The paper (real robot, GPT-4o) beside the simulator (stand-in VLM)\n\n" + paper_comparison_markdown(rows))
    written += [grid_dir / "table.md", grid_dir / "paper_comparison.md"]
    plots = [
        (MAIN_METHODS, "task_progress", "Main results: task progress", "main.png"),
        (MODALITY_METHODS, "task_progress", "Ablation of modality", "modality.png"),
        (MANAGEMENT_METHODS, "task_progress", "Ablation of management", "management.png"),
        (tuple(METHOD_NAMES), "api_calls_per_subtask", "Planner API calls per subtask", "api_calls.png"),
    ]
    for methods, metric, title, name in plots:
        path = plot_grouped(rows, methods, metric, title, grid_dir / name)
        if path is not None:
            written.append(path)
    return written


# --------------------------------------------------------------------------------------------
# analyses: Sentry window, memory scalability, Planner latency


def trial_dirs(grid_dir: Path, rows: Sequence[Row]) -> list[tuple[Row, Path]]:
    return [(r, grid_dir / r["trial_dir"]) for r in rows if r["status"] == "ok"]


def sentry_window_report(grid_dir: str | Path, windows: Sequence[int]) -> tuple[str, Path | None]:
    """Precision/recall of "done" per window length, pooled over every verdict of every trial.

    Trials live under GRID/trials/<task>/hime-w<K>/; the window comes from the label.
    """
    grid_dir = Path(grid_dir)
    rows = collect_rows(grid_dir)
    by_window: dict[int, Confusion] = {}
    progress: dict[int, list[float]] = {}
    for row, trial in trial_dirs(grid_dir, rows):
        k = int(str(row["method_label"]).rsplit("-w", 1)[1])
        by_window[k] = by_window.get(k, Confusion()) + sentry_confusion(read_trace(trial))
        progress.setdefault(k, []).append(float(row["task_progress"]))
    lines = ["| window N | trials | verdicts | TP | FP | FN | TN | precision | recall | task progress |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for k in windows:
        c = by_window.get(k, Confusion())
        lines.append(f"| {k} | {len(progress.get(k, []))} | {c.total} | {c.tp} | {c.fp} | {c.fn} | {c.tn} | "
                     f"{_pct(c.precision)} | {_pct(c.recall)} | "
                     f"{format_interval(mean_ci(progress.get(k, []), bounds=(0, 1)), 'task_progress')} |")
    present = [k for k in windows if by_window.get(k, Confusion()).total]
    if not present:
        return "\n".join(lines) + "\n", None
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.5, 3.2))
    ax = fig.subplots()
    for name in ("precision", "recall"):
        ys = [getattr(by_window[k], name) for k in present]
        ax.plot(present, [math.nan if y is None else 100 * y for y in ys], marker="o", label=name)
    ax.set_xscale("log", base=2)
    ax.set_xticks(present, [str(k) for k in present])
    ax.set_xlabel("Sentry window (frames)")
    ax.set_ylabel("%")
    ax.set_ylim(0, 105)
    ax.set_title("Sentry 'done' detection vs window")
    ax.legend()
    ax.grid(alpha=0.3)
    return "\n".join(lines) + "\n", _save(fig, grid_dir / "sentry_window.png")


def scalability_report(grid_dir: str | Path) -> str:
    """Memory size and progress per number of Object Search rounds (task label `...-r<K>`)."""
    grid_dir = Path(grid_dir)
    rows = [r for r in collect_rows(grid_dir) if r["status"] == "ok"]
    by_rounds: dict[int, list[Row]] = {}
    for r in rows:
        by_rounds.setdefault(int(str(r["task_label"]).rsplit("-r", 1)[1]), []).append(r)
    lines = ["| rounds | trials | subtasks | memory size | task progress |", "|---|---|---|---|---|"]
    for k in sorted(by_rounds):
        group = by_rounds[k]
        subtasks = sorted({int(r["subtasks_total"]) for r in group})
        lines.append(f"| {k} | {len(group)} | {', '.join(map(str, subtasks))} | "
                     f"{format_interval(mean_ci((float(r['memory_size']) for r in group), bounds=(0, math.inf)), 'memory_size')} | "
                     f"{format_interval(mean_ci((float(r['task_progress']) for r in group), bounds=(0, 1)), 'task_progress')} |")
    return "\n".join(lines) + "\n"


def latency_report(grid_dirs: Sequence[str | Path]) -> str:
    """Planner latency percentiles and completion tokens per endpoint, over every finished trial."""
    calls = []
    for grid_dir in map(Path, grid_dirs):
        for _, trial in trial_dirs(grid_dir, collect_rows(grid_dir)):
            calls.extend(planner_calls(read_trace(trial)))
    lines = ["| endpoint | Planner calls | P50 (s) | P90 (s) | P99 (s) | mean completion tokens | turns/call |",
             "|---|---|---|---|---|---|---|"]
    for s in latency_stats(calls):
        lines.append(f"| {s.endpoint} | {s.calls} | {s.p50_s:.2f} | {s.p90_s:.2f} | {s.p99_s:.2f} | "
                     f"{s.mean_completion_tokens:.1f} | {s.mean_turns:.2f} |")
    return "\n".join(lines) + "\n"


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


# --------------------------------------------------------------------------------------------
# report.html of one episode

_CSS = """body{font-family:sans-serif;margin:1.5em;max-width:1200px}table{border-collapse:collapse}
td,th{border:1px solid #ccc;padding:3px 6px;vertical-align:top;font-size:13px}th{background:#eee}
pre{margin:0;white-space:pre-wrap;font-size:12px}.subtask{background:#eef6ff}.sentry_verdict.done{background:#eaffea}
.fault{background:#ffeaea}.user_message{background:#fff8e0}img.thumb{height:72px}.gallery img{height:96px;margin:2px}"""

TIMELINE_EVENTS = ("episode_start", "subtask", "sentry_verdict", "planner_invocation", "planner_request",
                   "planner_turn", "memory_op", "memory_op_rejected", "keyframes", "user_message", "fault",
                   "gt_progress", "memory_check", "episode_end")
"""Everything but the per-tick noise (tick_stats, chunk, sentry_request: the verdict says it)."""
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


def write_report_html(run_dir: str | Path) -> Path:
    """RUN_DIR/report.html: the summary, the episode's timeline and the keyframes.

    Called by the runtime at the end of every episode, so it must not fail on a partial trace:
    it reports what is there. Images are referenced by paths relative to RUN_DIR so the
    directory can be moved or zipped as a whole.
    """
    run_dir = Path(run_dir)
    events = read_trace(run_dir) if (run_dir / "trace.jsonl").exists() else []
    summary = read_summary(run_dir)
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>HiMe episode {html.escape(run_dir.name)}"
             f"</title><style>{_CSS}</style></head><body><h1>Episode {html.escape(run_dir.name)}</h1>"]
    if summary is not None:
        cells = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(_short(v))}</td></tr>"
                        for k, v in summary.model_dump().items())
        parts.append(f"<h2>Summary</h2><table>{cells}</table>")
    else:
        parts.append("<p><b>No summary.json</b> (episode unfinished or crashed).</p>")
    parts.append("<h2>Timeline</h2><table><tr><th>step</th><th>t (s)</th><th>event</th><th>details</th></tr>")
    for e in events:
        kind = str(e.get("event"))
        if kind not in TIMELINE_EVENTS:
            continue
        css = kind + (" done" if kind == "sentry_verdict" and e.get("done") else "")
        t = e.get("t")
        t_text = f"{t:.1f}" if isinstance(t, int | float) else ""
        parts.append(f"<tr class='{html.escape(css)}'><td>{e.get('step', '')}</td><td>{t_text}</td>"
                     f"<td>{html.escape(kind)}</td><td>{_event_details(e, run_dir)}</td></tr>")
    parts.append("</table>")
    frames_dir = run_dir / "frames"
    frames = sorted(p for p in frames_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES) \
        if frames_dir.is_dir() else []
    if frames:
        imgs = "".join(f"<a href='{html.escape(_rel(f, run_dir))}'><img src='{html.escape(_rel(f, run_dir))}' "
                       f"title='{html.escape(f.name)}'></a>" for f in frames)
        parts.append(f"<h2>Keyframes ({len(frames)})</h2><div class='gallery'>{imgs}</div>")
    parts.append("</body></html>")
    path = run_dir / "report.html"
    tmp = path.with_suffix(".html.tmp")
    tmp.write_text("".join(parts))
    tmp.replace(path)
    return path


def _event_details(e: Mapping[str, Any], run_dir: Path) -> str:
    kind = e.get("event")
    esc = html.escape
    if kind == "subtask":
        return f"<b>#{e.get('index')}</b> {esc(str(e.get('text', '')))}"
    if kind == "sentry_verdict":
        truth = "" if e.get("truth") is None else f" (truth: {'done' if e['truth'] else 'not done'})"
        return esc(str(e.get("subtask", ""))) + " → <b>" + ("done" if e.get("done") else "not done") + "</b>" + truth
    if kind == "planner_request":
        return (f"turn {esc(str(e.get('turn')))} · {float(e.get('latency_s') or 0):.2f} s · "
                f"{e.get('prompt_tokens', 0)}+{e.get('completion_tokens', 0)} tokens · "
                f"{e.get('images', 0)} images · {esc(str(e.get('endpoint') or e.get('model') or ''))}")
    if kind == "planner_turn":
        head = f"turn {esc(str(e.get('turn')))}" + (f" ({esc(str(e['kind']))})" if e.get("kind") else "")
        body = []
        for key in ("summary", "queries", "operations", "ignored_ops", "plan"):
            value = e.get(key)
            if value:
                text = value if isinstance(value, str) else json.dumps(value, ensure_ascii=False, indent=None)
                body.append(f"<pre><b>{key}</b>: {esc(text)}</pre>")
        return head + "".join(body)
    if kind == "memory_op":
        image = e.get("image")
        thumb = ""
        if image:
            rel = esc(_rel(Path(str(image)), run_dir))
            thumb = f"<br><a href='{rel}'><img class='thumb' src='{rel}'></a>"
        elif e.get("image_step") is not None:
            thumb = f" (keyframe of step {esc(str(e['image_step']))})"
        tags = ", ".join(map(str, e.get("tags") or []))
        return (f"<b>{esc(str(e.get('op')))}</b> #{esc(str(e.get('id')))} [{esc(tags)}] "
                f"{esc(str(e.get('text') or ''))}{thumb}")
    if kind == "memory_check":
        return f"needed: {esc(json.dumps(e.get('needed'), ensure_ascii=False))} · hit: <b>{e.get('hit')}</b>"
    if kind == "gt_progress":
        return f"{e.get('done')}/{e.get('total')} ground-truth subtasks done"
    if kind in ("user_message", "fault"):
        return esc(" ".join(str(e.get(k, "")) for k in ("kind", "text", "message") if e.get(k)))
    rest = json.dumps({k: v for k, v in e.items() if k not in ("event", "step", "t")}, ensure_ascii=False)
    if len(rest) <= 200:
        return esc(rest)
    return f"<details><summary>{esc(rest[:120])}…</summary><pre>{esc(rest)}</pre></details>"


def _short(value: Any) -> str:
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def _rel(path: Path, run_dir: Path) -> str:
    """A path relative to the run directory (traces may hold absolute or run-relative paths)."""
    if not path.is_absolute():
        return path.as_posix()
    try:
        return path.resolve().relative_to(run_dir.resolve()).as_posix()
    except ValueError:
        return os.path.relpath(path, run_dir)


# --------------------------------------------------------------------------------------------
# the paper's numbers beside the simulator's

PAPER_PROGRESS: dict[str, dict[str, float]] = {
    # hime-paper.tex: table "Comparison of different methods" and the text of sections 4-5.
    # Real robot (WidowX-250s), GPT-4o Planner, Qwen3-VL-8B Sentry, 20 trials per method.
    "hime": {"object_search": 92, "counting": 92, "rearrangement": 87, "average": 90},
    "flat_memory": {"object_search": 64, "counting": 58, "rearrangement": 73, "average": 65},
    "transient": {"average": 14},
    "transient_sentry": {"counting": 23, "average": 26},
    "hime_wo_sentry": {"average": 68},
    "only_text": {"object_search": 74, "counting": 91},
    "only_image": {"object_search": 86, "counting": 78},
    "fifo": {"rearrangement": 64, "average": 68},
    "no_management": {"average": 86},
    "limited_active": {"rearrangement": 80},
}
PAPER_API_CALLS = {"hime": {"object_search": 1.8, "counting": 2.6, "rearrangement": 1.4},
                   "flat_memory": {"object_search": 5.4, "counting": 4.8, "rearrangement": 6.2}}
PAPER_MEMORY_HIT = {"hime": {"object_search": 94, "counting": 98, "rearrangement": 92},
                    "flat_memory": {"object_search": 68, "counting": 61, "rearrangement": 76}}


def paper_comparison_markdown(rows: Sequence[Row]) -> str:
    """Paper | simulator, per task and on average, for progress, API calls and memory hit.

    The paper's numbers are real-robot runs with GPT-4o; the simulator's use the stand-in VLM.
    They are put side by side to compare trends (ordering of methods), not to claim equality.
    """
    stats = group_stats(rows)
    pooled = pooled_by_method(rows)
    methods = sorted({m for _, m in stats} | set(PAPER_PROGRESS), key=_method_rank)
    columns = [*TASK_ORDER, "average"]

    def sim(method: str, task: str, metric: str) -> str:
        s = pooled.get(method) if task == "average" else stats.get((task, method))
        return format_interval(s.metrics[metric], metric) if s is not None else "not run"

    def table(paper: Mapping[str, Mapping[str, float]], metric: str, unit: str, only: Sequence[str]) -> str:
        head = "| method | " + " | ".join(f"{TASK_NAMES.get(c, 'Average')} paper | sim" for c in columns) + " |"
        lines = [head, "|---|" + "---|---|" * len(columns)]
        for m in only:
            cells = []
            for c in columns:
                p = paper.get(m, {}).get(c)
                cells.append(("-" if p is None else f"{p:g}{unit}") + " | " + sim(m, c, metric))
            lines.append(f"| {METHOD_NAMES.get(m, m)} | " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"

    return ("### Task progress\n\n" + table(PAPER_PROGRESS, "task_progress", "%", methods)
            + "\n### API calls per subtask\n\n" + table(PAPER_API_CALLS, "api_calls_per_subtask", "", methods)
            + "\n### Memory hit rate\n\n" + table(PAPER_MEMORY_HIT, "memory_hit_rate", "%", methods))
