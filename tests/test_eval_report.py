"""Reports from hand-made grids and run directories: results.csv, table.md, PNGs, analyses, HTML."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from PIL import Image

from eval_helpers import write_run_dir, write_trial
from hime.eval.__main__ import main
from hime.eval.metrics import mean_ci
from hime.eval.report import format_interval, write_grid_report, write_report_html
from hime.eval.runner import TrialSpec
from hime.schema import EpisodeSummary


def _grid(tmp_path: Path) -> Path:
    grid = tmp_path / "grid"
    # progress per seed: hime 6/6, 5/6, 4/6 ; transient 1/6, 2/6, 0/6 ; on two tasks
    for task in ("object_search", "counting"):
        for seed, (h, t) in enumerate([(6, 1), (5, 2), (4, 0)]):
            write_trial(grid, TrialSpec(task=task, method="hime", seed=seed), done=h, total=6,
                        checks=[True, seed != 2], memory=[("CREATE", 0), ("CREATE", 1)])
            write_trial(grid, TrialSpec(task=task, method="transient", seed=seed), done=t, total=6,
                        invocations=[[(0.5, 40)]] * 9)
    write_trial(grid, TrialSpec(task="counting", method="only_text", seed=0), done=3, total=6)
    failed = TrialSpec(task="counting", method="only_text", seed=1)
    d = failed.directory(grid)
    d.mkdir(parents=True)
    (d / "spec.json").write_text(failed.model_dump_json())
    (d / "failed.json").write_text('{"returncode": 1, "reason": "no valid summary.json"}')
    return grid


def test_grid_report_writes_csv_table_and_plots(tmp_path: Path) -> None:
    grid = _grid(tmp_path)
    written = {p.name for p in write_grid_report(grid)}
    assert {"results.csv", "table.md", "main.png", "modality.png", "api_calls.png"} <= written
    assert "management.png" not in written  # none of its methods ran: no empty plot
    with (grid / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 14
    assert set(EpisodeSummary.model_fields) <= set(rows[0])
    assert [r["status"] for r in rows].count("failed") == 1
    hime = [r for r in rows if r["method_label"] == "hime" and r["task_label"] == "counting"]
    assert sorted(float(r["task_progress"]) for r in hime) == pytest.approx([4 / 6, 5 / 6, 1.0])
    table = (grid / "table.md").read_text()
    expected = format_interval(mean_ci([1.0, 5 / 6, 4 / 6], bounds=(0, 1)), "task_progress")
    assert expected.startswith("83% [")
    hime_line = next(line for line in table.splitlines() if line.startswith("| HiMe (Ours) | 3 |"))
    assert expected in hime_line
    # memory hit per trial 2/2, 2/2, 1/2; memory size 2 in every trial
    assert format_interval(mean_ci([1.0, 1.0, 0.5], bounds=(0, 1)), "memory_hit_rate") in hime_line
    assert hime_line.rstrip().endswith("| 2.00 [2.00, 2.00] |")
    assert "| Only text | 1 (+1 failed) |" in table
    assert "## Average over tasks (trials pooled)" in table
    transient_line = next(line for line in table.splitlines() if line.startswith("| Transient Memory | 3 |"))
    assert "1.50 [1.50, 1.50]" in transient_line  # 9 requests / 6 subtasks in every trial
    assert "| - |" in transient_line  # no memory checks: hit rate undefined, not 0%
    comparison = (grid / "paper_comparison.md").read_text()
    hime_row = next(line for line in comparison.splitlines() if line.startswith("| HiMe (Ours) |"))
    assert hime_row.startswith(f"| HiMe (Ours) | 92% | {expected} | 92% | {expected} | 87% | not run | 90% |")
    for name in ("main.png", "modality.png", "api_calls.png"):
        with Image.open(grid / name) as img:
            assert img.format == "PNG" and img.width > 300 and img.height > 200


def test_report_html_shows_the_timeline_and_keyframes_by_relative_path(tmp_path: Path) -> None:
    run = write_run_dir(tmp_path / "run", verdicts=[(True, True), (False, None)],
                        memory=[("CREATE", 0), ("UPDATE", 0)], checks=[True], frames=3)
    path = write_report_html(run)
    assert path == run / "report.html"
    page = path.read_text()
    assert "pick up tomato from tomato plate and place it to bowl #1" in page  # subtask
    assert "inspect recipe card → <b>done</b> (truth: done)" in page  # Sentry verdict
    assert "turn 2 · 2.00 s · 1000+200 tokens" in page  # Planner request
    assert "looked at the card" in page  # Planner turn
    assert "<b>CREATE</b> #0 [recipe card] record 0 &lt;b&gt;" in page  # memory op, escaped
    assert "<img class='thumb' src='frames/key0.png'>" in page
    assert "recipe card &amp; put 2 servings" in page  # user message, escaped
    assert "planner_protocol turn 1: no &lt;plan_list&gt;" in page  # fault
    assert page.count("<img src='frames/key") == 3  # keyframe gallery
    assert str(tmp_path) not in page  # relative paths only: the run directory can move
    assert "tick_stats" not in page


def test_report_html_of_an_unfinished_episode(tmp_path: Path) -> None:
    run = write_run_dir(tmp_path / "run", truncate_last=True, summary=False, frames=0)
    page = write_report_html(run).read_text()
    assert "No summary.json" in page and "gt_progress" in page


def test_cli_report_only_rebuilds_tables_and_analyses(tmp_path: Path) -> None:
    grid = _grid(tmp_path)
    sentry = grid / "sentry"
    for k, verdicts in ((1, [(True, False), (False, True), (False, True)]), (8, [(True, True), (False, True)])):
        write_trial(sentry, TrialSpec(task="counting", method="hime", seed=0, method_label=f"hime-w{k}"),
                    verdicts=verdicts)
    scal = grid / "scalability"
    for k, done in ((1, 4), (2, 6)):
        write_trial(scal, TrialSpec(task="object_search", method="hime", seed=0, task_label=f"object_search-r{k}"),
                    done=done, total=4 * k, memory=[("CREATE", i) for i in range(3 * k)])
    assert main(["--report-only", "--out", str(grid)]) == 0
    analyses = (grid / "analyses.md").read_text()
    assert "| 1 | 1 | 3 | 0 | 1 | 2 | 0 | 0% | 0% |" in analyses
    assert "| 8 | 1 | 2 | 1 | 0 | 1 | 0 | 100% | 50% |" in analyses
    assert "| 1 | 1 | 4 | 3.00 | 100% |" in analyses
    assert "| 2 | 1 | 8 | 6.00 | 75% |" in analyses
    assert "| hime-standin |" in analyses
    assert (sentry / "sentry_window.png").exists() and (grid / "table.md").exists()
    assert len((sentry / "results.csv").read_text().splitlines()) == 3  # header + 2 trials
    assert len((scal / "results.csv").read_text().splitlines()) == 3


def test_cli_rejects_unknown_names_and_missing_seeds(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--methods", "hime,bogus", "--trials", "1", "--out", str(tmp_path)])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(["--methods", "hime", "--out", str(tmp_path)])
    assert exc.value.code == 2
