"""Clocks and RateLoop: exact ticks on a manual clock, no drift, late ticks skipped and counted."""

from __future__ import annotations

import math
import time

import pytest

from swarmlink.clock import Clock, ManualClock, MonotonicClock, RateLoop


def test_manual_clock_moves_only_when_told_and_keeps_wall_and_monotonic_together():
    clock = ManualClock(start_monotonic_s=5.0, start_wall_s=1_000.0)
    assert (clock.monotonic_s(), clock.wall_s()) == (5.0, 1_000.0)
    clock.advance(0.25)
    clock.sleep_s(0.5)
    clock.sleep_s(-1.0)
    assert (clock.monotonic_s(), clock.wall_s()) == (5.75, 1_000.75)
    assert clock.slept_s == 0.5


@pytest.mark.parametrize("dt_s", [-0.1, math.nan, math.inf])
def test_manual_clock_refuses_to_go_back_or_to_nonfinite_steps(dt_s):
    with pytest.raises(ValueError, match="dt_s must be"):
        ManualClock().advance(dt_s)


def test_both_clocks_satisfy_the_protocol():
    clocks: list[Clock] = [MonotonicClock(), ManualClock()]
    for clock in clocks:
        assert isinstance(clock.monotonic_s(), float)
        assert isinstance(clock.wall_s(), float)


def test_monotonic_clock_reads_the_real_clocks():
    clock = MonotonicClock()
    assert abs(clock.wall_s() - time.time()) < 1.0
    before = clock.monotonic_s()
    clock.sleep_s(0.001)
    assert clock.monotonic_s() >= before


@pytest.mark.parametrize("rate_hz", [0.0, -5.0, math.nan, math.inf])
def test_rate_loop_refuses_a_rate_that_is_not_finite_and_positive(rate_hz):
    with pytest.raises(ValueError, match="rate_hz must be"):
        RateLoop(rate_hz, ManualClock())


def test_first_tick_is_immediate_and_anchors_the_schedule():
    clock = ManualClock(start_monotonic_s=100.0)
    loop = RateLoop(10.0, clock)
    clock.advance(3.0)  # setup time before the loop starts must not make tick 0 late
    assert loop.wait_next() == 103.0
    assert (loop.ticks, loop.late_ticks, clock.slept_s) == (1, 0, 0.0)


def test_ten_thousand_ticks_do_not_drift():
    clock = ManualClock(start_monotonic_s=0.0)
    loop = RateLoop(30.0, clock)  # 1/30 is not exact in binary: additions would accumulate
    ticks = [loop.wait_next() for _ in range(10_001)]
    assert ticks[-1] == pytest.approx(10_000 / 30.0, abs=1e-9)
    for k in (1, 999, 5000, 10_000):
        assert ticks[k] == pytest.approx(k / 30.0, abs=1e-12 * max(1, k))
    assert clock.monotonic_s() == pytest.approx(10_000 / 30.0, abs=1e-9)
    assert (loop.ticks, loop.late_ticks, loop.skipped_ticks) == (10_001, 0, 0)


def test_work_shorter_than_a_period_does_not_shift_the_schedule():
    clock = ManualClock()
    loop = RateLoop(10.0, clock)
    loop.wait_next()
    for k in range(1, 101):
        clock.advance(0.07)  # 70 % of the period spent working
        assert loop.wait_next() == pytest.approx(k * 0.1, abs=1e-9)
    assert loop.late_ticks == 0


def test_a_tick_late_by_less_than_a_period_returns_at_once_without_skipping():
    clock = ManualClock()
    loop = RateLoop(10.0, clock)
    loop.wait_next()
    clock.advance(0.15)  # tick 1 was due at 0.1: late by half a period
    slept_before = clock.slept_s
    assert loop.wait_next() == pytest.approx(0.1)
    assert clock.slept_s == slept_before
    assert loop.wait_next() == pytest.approx(0.2)  # back on the grid
    assert (loop.late_ticks, loop.skipped_ticks) == (0, 0)


def test_a_tick_late_by_more_than_a_period_skips_ahead_and_is_counted_once():
    clock = ManualClock()
    loop = RateLoop(10.0, clock)
    loop.wait_next()
    clock.advance(0.45)  # ticks 1..4 (0.1 .. 0.4) all passed while we were busy
    assert loop.wait_next() == pytest.approx(0.4)  # the latest one due, not a burst of four
    assert (loop.late_ticks, loop.skipped_ticks) == (1, 3)
    assert loop.wait_next() == pytest.approx(0.5)  # the grid is kept
    assert clock.monotonic_s() == pytest.approx(0.5)
    assert (loop.ticks, loop.late_ticks) == (3, 1)


def test_repeated_stalls_count_each_late_tick_and_keep_the_grid():
    clock = ManualClock()
    loop = RateLoop(50.0, clock)
    loop.wait_next()
    for _ in range(100):
        clock.advance(0.05)  # 2.5 periods of work every tick
        tick_s = loop.wait_next()
        assert tick_s <= clock.monotonic_s()
        assert round(tick_s * 50.0) == pytest.approx(tick_s * 50.0, abs=1e-6)
    assert loop.late_ticks == 100
    assert loop.ticks == 101


def test_deadline_needs_a_schedule_first():
    loop = RateLoop(10.0, ManualClock())
    with pytest.raises(RuntimeError, match="no schedule"):
        loop.deadline_s(1)
    loop.wait_next()
    assert loop.deadline_s(3) == pytest.approx(0.3)


def test_rate_loop_on_the_real_clock_never_returns_early_and_stays_on_its_grid():
    loop = RateLoop(100.0, MonotonicClock())
    start_s = loop.wait_next()
    for _ in range(10):
        tick_s = loop.wait_next()
        assert time.monotonic() >= tick_s  # never returns before its scheduled time
    # A loaded machine may make the loop skip ticks, but every tick stays on the 10 ms grid.
    ticks_since_start = loop.ticks - 1 + loop.skipped_ticks
    assert tick_s == pytest.approx(start_s + ticks_since_start * 0.01, abs=1e-9)
