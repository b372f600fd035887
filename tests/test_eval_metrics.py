"""Metrics on hand-made traces: each expected value is worked out by hand in the test."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from eval_helpers import write_run_dir
from hime.eval.flat_keyframes import cluster_keyframes
from hime.eval.metrics import (
    Confusion,
    group_stats,
    latency_stats,
    mean_ci,
    planner_calls,
    read_summary,
    read_trace,
    sentry_confusion,
    trace_metrics,
)


def test_trace_metrics_match_the_hand_computation_and_the_summary(tmp_path: Path) -> None:
    # 3 Planner calls: two-turn, two-turn, one re-asked turn = 5 HTTP requests, 6 gt subtasks
    run = write_run_dir(tmp_path / "r", done=4, total=6,
                        invocations=[[(1.0, 100), (2.0, 200)], [(1.5, 150), (2.5, 250)], [(3.0, 300)]],
                        checks=[True, False, True, True],
                        memory=[("CREATE", 0), ("CREATE", 1), ("UPDATE", 0), ("CREATE", 2), ("DELETE", 1)])
    m = trace_metrics(read_trace(run))
    assert m["task_progress"] == pytest.approx(4 / 6)
    assert m["planner_requests"] == 5
    assert m["api_calls_per_subtask"] == pytest.approx(5 / 6)
    assert m["memory_hit_rate"] == pytest.approx(3 / 4)
    assert m["memory_size"] == 2
    summary = read_summary(run)
    assert summary is not None
    for key, value in m.items():
        assert getattr(summary, key) == pytest.approx(value), key


def test_memory_size_replays_operations_without_memory_changed(tmp_path: Path) -> None:
    run = write_run_dir(tmp_path / "r", memory=[("CREATE", 0), ("CREATE", 1), ("DELETE", 0), ("CREATE", 3)])
    events = [e for e in read_trace(run) if e["event"] != "memory_changed"]
    assert trace_metrics(events)["memory_size"] == 2


def test_no_memory_checks_means_undefined_hit_rate_and_oracle_turns_are_not_requests() -> None:
    events = [
        {"event": "planner_invocation", "step": 0, "t": 0},
        {"event": "planner_turn", "step": 0, "t": 0, "turn": 1, "kind": "oracle"},
        {"event": "gt_progress", "step": 5, "t": 0.5, "done": 1, "total": 6},
    ]
    m = trace_metrics(events)
    assert m["memory_hit_rate"] is None
    assert m["planner_requests"] == 0
    assert m["api_calls_per_subtask"] == 0.0


def test_retries_reported_as_attempts_count_as_requests() -> None:
    events = [{"event": "planner_request", "step": 0, "t": 0, "latency_s": 1, "attempts": 3},
              {"event": "planner_request", "step": 1, "t": 0, "latency_s": 1},
              {"event": "gt_progress", "step": 1, "t": 0, "done": 0, "total": 2}]
    assert trace_metrics(events)["planner_requests"] == 4
    assert trace_metrics(events)["api_calls_per_subtask"] == 2.0


def test_truncated_last_line_is_dropped_but_a_corrupt_middle_line_is_an_error(tmp_path: Path) -> None:
    run = write_run_dir(tmp_path / "r", truncate_last=True)
    events = read_trace(run)
    assert events[-1]["event"] == "episode_end"
    lines = (run / "trace.jsonl").read_text().splitlines()
    lines.insert(2, "{not json")
    (run / "trace.jsonl").write_text("\n".join(lines))
    with pytest.raises(ValueError, match=r"trace.jsonl:3"):
        read_trace(run)


def test_half_written_summary_reads_as_missing(tmp_path: Path) -> None:
    run = write_run_dir(tmp_path / "r")
    text = (run / "summary.json").read_text()
    (run / "summary.json").write_text(text[: len(text) // 2])
    assert read_summary(run) is None


def test_t_interval_against_a_known_computation() -> None:
    # mean 0.7, sd 0.2, sem 0.2/sqrt(3), t(0.975, df=2) = 4.302653 (standard table)
    iv = mean_ci([0.5, 0.7, 0.9])
    half = 4.302653 * 0.2 / math.sqrt(3)
    assert iv.n == 3
    assert iv.mean == pytest.approx(0.7)
    assert iv.low == pytest.approx(0.7 - half, abs=1e-6)
    assert iv.high == pytest.approx(0.7 + half, abs=1e-6)
    # 20 trials as the paper: t(0.975, 19) = 2.093024
    xs = [i / 19 for i in range(20)]
    sd = math.sqrt(sum((x - 0.5) ** 2 for x in xs) / 19)
    assert mean_ci(xs).half_width == pytest.approx(2.093024 * sd / math.sqrt(20), rel=1e-6)


def test_interval_edge_cases() -> None:
    assert mean_ci([]).n == 0
    one = mean_ci([0.4, None])
    assert one.n == 1 and one.mean == 0.4 and math.isnan(one.low)
    same = mean_ci([1.0, 1.0, 1.0])
    assert same.low == same.high == 1.0
    assert mean_ci([0.0, 1.0], confidence=0.99).half_width > mean_ci([0.0, 1.0]).half_width


def test_group_stats_scores_finished_trials_and_counts_failed_ones() -> None:
    rows = [
        {"task_label": "counting", "method_label": "hime", "status": "ok", "task_progress": "1.0",
         "api_calls_per_subtask": "2", "memory_hit_rate": "", "memory_size": "4"},
        {"task_label": "counting", "method_label": "hime", "status": "ok", "task_progress": "0.5",
         "api_calls_per_subtask": "1", "memory_hit_rate": "0.5", "memory_size": "2"},
        {"task_label": "counting", "method_label": "hime", "status": "failed", "task_progress": ""},
    ]
    s = group_stats(rows)[("counting", "hime")]
    assert (s.trials, s.failed) == (2, 1)
    assert s.metrics["task_progress"].mean == pytest.approx(0.75)
    assert s.metrics["memory_hit_rate"].n == 1  # the undefined value is left out, not counted as 0
    assert s.metrics["memory_size"].mean == 3


def test_sentry_precision_recall_from_verdicts_with_truth(tmp_path: Path) -> None:
    verdicts = [(True, True), (True, False), (False, True), (False, True), (False, False), (True, None)]
    run = write_run_dir(tmp_path / "r", verdicts=verdicts)
    c = sentry_confusion(read_trace(run))
    assert (c.tp, c.fp, c.fn, c.tn) == (1, 1, 2, 1)  # the verdict without truth is left out
    assert c.precision == pytest.approx(0.5)
    assert c.recall == pytest.approx(1 / 3)
    assert Confusion().precision is None and Confusion().recall is None
    assert (c + c).tp == 2


def test_planner_latency_is_end_to_end_per_call_and_per_endpoint(tmp_path: Path) -> None:
    a = write_run_dir(tmp_path / "a", invocations=[[(1.0, 100), (2.0, 200)], [(4.0, 50)]], model="m1")
    b = write_run_dir(tmp_path / "b", invocations=[[(10.0, 10)]], model="m2")
    calls = planner_calls(read_trace(a)) + planner_calls(read_trace(b))
    assert [(c.endpoint, c.turns, c.latency_s, c.completion_tokens) for c in calls] == [
        ("m1", 2, 3.0, 300), ("m1", 1, 4.0, 50), ("m2", 1, 10.0, 10)]
    stats = {s.endpoint: s for s in latency_stats(calls)}
    assert stats["m1"].calls == 2
    assert stats["m1"].p50_s == pytest.approx(3.5)  # linear interpolation between 3 and 4
    assert stats["m1"].p90_s == pytest.approx(3.9)
    assert stats["m1"].mean_completion_tokens == pytest.approx(175)
    assert stats["m2"].p99_s == 10.0


def test_planner_calls_without_invocation_markers_group_by_turn_number() -> None:
    events = [{"event": "planner_turn", "step": 0, "t": 0, "turn": 1, "latency_s": 1.0, "endpoint": "e"},
              {"event": "planner_turn", "step": 0, "t": 0, "turn": 2, "latency_s": 2.0, "endpoint": "e"},
              {"event": "planner_turn", "step": 9, "t": 0, "turn": 1, "latency_s": 5.0, "endpoint": "e"}]
    assert [c.latency_s for c in planner_calls(events)] == [3.0, 5.0]


def test_cluster_keyframes_single_linkage_median_and_fifo() -> None:
    # clusters {1,3,5} {20} {30,32,36,41} (chain: each gap <= 5) -> lower medians 3, 20, 32
    assert cluster_keyframes([5, 1, 3, 20, 41, 36, 30, 32]) == [3, 20, 32]
    # a gap of exactly the merge distance links, one more does not
    assert cluster_keyframes([0, 5]) == [0]
    assert cluster_keyframes([0, 6]) == [0, 6]
    # repeated nominations weigh in the median
    assert cluster_keyframes([10, 12, 12, 12]) == [12]
    # FIFO: only the last 8 representatives survive
    assert cluster_keyframes([10 * i for i in range(12)]) == [10 * i for i in range(4, 12)]
    assert cluster_keyframes([0, 1, 2], merge_distance=0) == [0, 1, 2]
    assert cluster_keyframes([]) == []
    with pytest.raises(ValueError):
        cluster_keyframes([-1])


def test_interval_is_clipped_to_the_metric_range() -> None:
    raw = mean_ci([0.0, 1.0, 1.0])
    assert raw.low < 0 and raw.high > 1
    clipped = mean_ci([0.0, 1.0, 1.0], bounds=(0.0, 1.0))
    assert (clipped.low, clipped.high) == (0.0, 1.0) and clipped.mean == raw.mean
