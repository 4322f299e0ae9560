"""Clocks and RateLoop: exact ticks on a manual clock, no drift, late ticks skipped and counted."""

from __future__ import annotations

import inspect
import math
import threading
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


@pytest.mark.parametrize("field", ["start_monotonic_s", "start_wall_s"])
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_manual_clock_refuses_a_nonfinite_start(field, value):
    with pytest.raises(ValueError, match=field):
        ManualClock(**{field: value})


def _protocol_methods() -> dict[str, inspect.Signature]:
    return {name: inspect.signature(member) for name, member in vars(Clock).items()
            if callable(member) and not name.startswith("_")}


@pytest.mark.parametrize("clock_type", [MonotonicClock, ManualClock])
def test_both_clocks_implement_every_protocol_method_with_its_signature(clock_type):
    # Clock is a structural Protocol that only mypy checks; RateLoop calls monotonic_s, sleep_s
    # and wait_event_s. Catches a clock missing a method or with a renamed/re-typed parameter.
    methods = _protocol_methods()
    assert set(methods) >= {"monotonic_s", "wall_s", "sleep_s", "wait_event_s"}
    for name, signature in methods.items():
        assert inspect.signature(getattr(clock_type, name)) == signature, f"{clock_type.__name__}.{name}"


@pytest.mark.parametrize("make_clock", [MonotonicClock, ManualClock])
def test_sleep_s_advances_the_clocks_own_monotonic_reading_by_at_least_the_duration(make_clock):
    # What RateLoop relies on: after sleep_s(d), monotonic_s() has moved on by >= d. Catches a
    # sleep that returns at once, a ManualClock that does not advance, or a wrong unit (ms).
    clock = make_clock()
    before_s = clock.monotonic_s()
    clock.sleep_s(0.02)
    elapsed_s = clock.monotonic_s() - before_s
    assert 0.02 <= elapsed_s < 1.0
    if isinstance(clock, ManualClock):
        assert elapsed_s == 0.02 and clock.slept_s == 0.02  # exact: ManualClock ticks are exact


@pytest.mark.parametrize("make_clock", [MonotonicClock, ManualClock])
@pytest.mark.parametrize("duration_s", [0.0, -1.0])
def test_sleep_s_of_zero_or_less_returns_at_once_and_never_goes_back(make_clock, duration_s):
    # time.sleep(-1) raises ValueError: catches a MonotonicClock without the guard; catches a
    # ManualClock that adds a negative duration (time going back).
    clock = make_clock()
    before_s = clock.monotonic_s()
    clock.sleep_s(duration_s)
    elapsed_s = clock.monotonic_s() - before_s
    assert 0.0 <= elapsed_s < 0.05
    if isinstance(clock, ManualClock):
        assert (elapsed_s, clock.slept_s) == (0.0, 0.0)


def test_monotonic_clock_sleep_s_really_blocks_for_the_duration():
    clock = MonotonicClock()
    start_s = time.monotonic()
    clock.sleep_s(0.02)
    assert 0.02 <= time.monotonic() - start_s < 1.0


def test_monotonic_clock_readings_are_time_monotonic_and_time_time():
    # Bracketing by the reference clocks catches a swapped pair (monotonic_s returning UNIX
    # time, or wall_s returning the monotonic origin) and any other time base.
    clock = MonotonicClock()
    before_s = time.monotonic()
    reading_s = clock.monotonic_s()
    assert before_s <= reading_s <= time.monotonic()
    before_s = time.time()
    reading_s = clock.wall_s()
    assert before_s <= reading_s <= time.time()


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


# -- waiting for a tick or an event (an agent reacting to a neighbour between ticks) --


def test_manual_clock_wait_event_is_true_at_once_if_set_else_sleeps_the_whole_timeout():
    clock = ManualClock(start_monotonic_s=10.0)
    event = threading.Event()
    assert clock.wait_event_s(event, 0.25) is False
    assert (clock.monotonic_s(), clock.slept_s) == (10.25, 0.25)
    event.set()
    assert clock.wait_event_s(event, 5.0) is True
    assert (clock.monotonic_s(), clock.slept_s) == (10.25, 0.25)  # no time passed
    assert event.is_set(), "the clock leaves the event set; the caller clears it"


def test_wait_next_or_returns_none_at_once_when_the_event_is_already_set_and_clears_it():
    clock = ManualClock(start_monotonic_s=0.0)
    loop = RateLoop(10.0, clock)
    loop.wait_next()
    clock.advance(0.03)
    wake = threading.Event()
    wake.set()
    assert loop.wait_next_or(wake) is None
    assert not wake.is_set()
    assert clock.monotonic_s() == 0.03 and clock.slept_s == 0.0, "a wake-up does not wait"
    assert (loop.ticks, loop.late_ticks, loop.skipped_ticks) == (1, 0, 0)  # no tick consumed


def test_wait_next_or_without_the_event_waits_for_the_tick_and_returns_its_time():
    clock = ManualClock(start_monotonic_s=0.0)
    loop = RateLoop(10.0, clock)
    loop.wait_next()
    clock.advance(0.04)
    wake = threading.Event()
    assert loop.wait_next_or(wake) == pytest.approx(0.1)
    assert clock.monotonic_s() == pytest.approx(0.1)  # slept exactly up to the deadline
    assert clock.slept_s == pytest.approx(0.06)
    assert loop.ticks == 2
    assert not wake.is_set()


def test_a_wake_up_does_not_shift_the_tick_grid():
    clock = ManualClock(start_monotonic_s=0.0)
    loop = RateLoop(10.0, clock)
    wake = threading.Event()
    assert loop.wait_next_or(wake) == 0.0
    for k in range(1, 51):
        clock.advance(0.01)
        wake.set()  # a neighbour's news mid-period: react, then keep waiting for the tick
        assert loop.wait_next_or(wake) is None
        clock.advance(0.02)  # the reaction's work
        assert loop.wait_next_or(wake) == pytest.approx(k * 0.1, abs=1e-9)
    assert (loop.ticks, loop.late_ticks, loop.skipped_ticks) == (51, 0, 0)


@pytest.mark.parametrize(("late_s", "expected_tick_s"), [(0.0, 0.1), (0.05, 0.1), (0.25, 0.3)])
def test_a_due_tick_wins_over_a_set_event_which_stays_set_for_the_next_call(late_s, expected_tick_s):
    clock = ManualClock(start_monotonic_s=0.0)
    loop = RateLoop(10.0, clock)
    loop.wait_next()
    clock.advance(0.1 + late_s)  # the tick at 0.1 is due (exactly, late, or more than a period)
    wake = threading.Event()
    wake.set()
    tick_s = loop.wait_next_or(wake)
    assert tick_s is not None, "a flood of wake-ups must not starve the fixed-rate ticks"
    assert tick_s == pytest.approx(expected_tick_s)  # more than a period late: skips like wait_next
    assert wake.is_set(), "the event is kept for the next call"
    assert loop.ticks == 2
    assert loop.wait_next_or(wake) is None  # ...which reacts to it at once
    assert not wake.is_set()
    assert clock.slept_s == 0.0


def test_the_first_wait_next_or_anchors_the_schedule_like_wait_next_even_with_the_event_set():
    clock = ManualClock(start_monotonic_s=100.0)
    loop = RateLoop(10.0, clock)
    clock.advance(3.0)
    wake = threading.Event()
    wake.set()
    assert loop.wait_next_or(wake) == 103.0  # tick 0 at once, not a wake-up
    assert (loop.ticks, loop.late_ticks, clock.slept_s) == (1, 0, 0.0)
    assert loop.deadline_s(1) == pytest.approx(103.1)
    assert wake.is_set()
    assert loop.wait_next_or(wake) is None
    assert loop.wait_next_or(wake) == pytest.approx(103.1)


def test_monotonic_clock_wait_event_returns_promptly_when_another_thread_sets_it():
    clock = MonotonicClock()
    event = threading.Event()
    setter = threading.Timer(0.05, event.set)
    start = time.monotonic()
    setter.start()
    try:
        assert clock.wait_event_s(event, 2.0) is True
    finally:
        setter.cancel()
        setter.join(2.0)
    assert time.monotonic() - start < 1.5, "woke on the event, not at the timeout"


def test_monotonic_clock_wait_event_times_out_false_and_a_negative_timeout_only_looks():
    clock = MonotonicClock()
    event = threading.Event()
    start = time.monotonic()
    assert clock.wait_event_s(event, 0.02) is False
    assert time.monotonic() - start >= 0.02
    start = time.monotonic()
    assert clock.wait_event_s(event, -1.0) is False
    assert time.monotonic() - start < 0.5
    event.set()
    assert clock.wait_event_s(event, -1.0) is True


def test_wait_next_or_on_the_real_clock_wakes_before_the_tick_when_another_thread_sets_it():
    loop = RateLoop(0.5, MonotonicClock())  # next tick 2 s away: only the event can end the wait
    wake = threading.Event()
    first_s = loop.wait_next_or(wake)
    setter = threading.Timer(0.05, wake.set)
    setter.start()
    try:
        assert loop.wait_next_or(wake) is None
    finally:
        setter.cancel()
        setter.join(2.0)
    assert time.monotonic() - first_s < 1.5
    assert not wake.is_set()
    assert loop.ticks == 1
