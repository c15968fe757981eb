"""``grasp bench load`` at a tiny size (real server, real loop process, real clients in
their own processes): the report has every part, whatever the machine's load. Its
numbers are the benchmark's business (docs/security.md), not this test's."""

from __future__ import annotations

import math

import pytest

from server.bench.load import (
    _last_change,
    _sent_after,
    format_report,
    run_load_bench,
    summarize_stops,
)


def test_the_deadman_summary_counts_the_trials_over_the_bound_and_the_early_ones() -> None:
    s = summarize_stops([0.26, 0.30, -0.05, 0.27], early=[2], bound_s=0.283)
    assert s["trials"] == 4
    assert s["p50_s"] == 0.26 and s["max_s"] == 0.30
    assert s["p95_s"] == 0.30  # nearest rank of 4
    assert s["over_bound"] == 1 and s["early_releases"] == 1
    empty = summarize_stops([], early=[], bound_s=0.283)
    assert empty["trials"] == 0 and math.isnan(empty["p50_s"]) and math.isnan(empty["max_s"])


def test_the_stop_is_the_first_tick_at_the_final_angle() -> None:
    ticks = [(1.0, 0.0), (1.1, 2.0), (1.2, 4.0), (1.3, 4.0), (1.4, 4.0)]
    assert _last_change(ticks, since=0.5) == 1.2
    assert _last_change([(1.0, 3.0), (1.1, 3.0)], since=0.5) == 0.5  # never moved


def test_the_command_went_out_after_the_sections_before_the_send() -> None:
    """Read, infer and control in a cycle without a deadman step; the sections up to
    the deadman step, in the order they ran, in one with it (start or after the read)."""
    plain = {"loop.read": 2.0, "loop.infer": 9.0, "loop.control": 0.1, "loop.send": 1.0}
    assert _sent_after({**plain, "model.backbone": 5.0}) == [
        "loop.read",
        "loop.infer",
        "loop.control",
    ]
    first = {"loop.deadman": 0.3, **plain}
    assert _sent_after(first) == ["loop.deadman"]
    mid = {"loop.read": 2.0, "loop.deadman": 0.3, "loop.infer": 9.0, "loop.send": 1.0}
    assert _sent_after(mid) == ["loop.read", "loop.deadman"]


@pytest.mark.slow
def test_a_tiny_run_reports_both_phases() -> None:
    r = run_load_bench(
        seconds=0.5,
        idle_seconds=0.5,
        flooders=1,
        observers=1,
        trials=2,
        idle_trials=1,
        hold_s=0.3,
    )
    for phase, trials in (("idle", 1), ("load", 2)):
        p = r[phase]
        assert p["deadman"]["trials"] == trials
        assert all(math.isfinite(s) for s in p["deadman"]["stops_s"])
        assert p["loop_cycles"] > 0 and p["loop_rate_hz"] > 0
        assert p["heartbeat_rtt_s"] is not None
        assert p["logins"]["tries"] >= 1
        assert p["refused"] == []
    assert r["loop_rate_ratio"] > 0
    assert sum(r["login_statuses"].values()) >= 1  # the flood was answered
    assert r["load_errors"] == []
    text = format_report(r)
    assert "loop rate ratio" in text and "legitimate logins" in text and "deadman stop" in text
