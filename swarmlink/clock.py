"""Time for agents: the ``Clock`` seam, the real clock, a manual clock, and ``RateLoop``.

This module owns one concept: where time comes from and how a fixed-rate loop keeps its beat.
Everything that needs "now" takes a ``Clock`` argument instead of calling ``time`` itself, so a
test or a simulation can drive it with ``ManualClock`` (skybrush ``timesync``, trio
``MockClock``). It must not know about vehicles, peers or the control law, and it never logs.

Two time bases, never mixed:

- ``monotonic_s()``: seconds on a clock that never jumps; for ages, deadlines and rates.
- ``wall_s()``: UNIX seconds; only for stamping messages that cross machine boundaries.

``RateLoop`` ticks at ``t0 + k / rate_hz`` for k = 0, 1, 2, ... where t0 is the moment of the
first ``wait_next()``. Computing each deadline from k (rather than adding the period to the
previous deadline) keeps float rounding from accumulating, so the loop does not drift however
long it runs. A caller that falls more than one period behind does not get a burst of
catch-up ticks (which would send a volley of stale setpoints): the loop skips to the latest
deadline already passed and counts one late tick.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Protocol

__all__ = ["Clock", "MonotonicClock", "ManualClock", "RateLoop"]


class Clock(Protocol):
    """Where an agent reads time, and how it waits.

    ``sleep_s`` is part of the seam (not only the two readings) so that ``RateLoop`` can wait on
    a ``ManualClock`` without blocking a test for real time.
    """

    def monotonic_s(self) -> float:
        """Seconds on a monotonic clock (arbitrary origin); for ages and deadlines."""
        ...

    def wall_s(self) -> float:
        """Wall-clock time in UNIX seconds; for stamps that other machines read."""
        ...

    def sleep_s(self, duration_s: float) -> None:
        """Block for ``duration_s`` seconds of this clock's monotonic time (0 returns at once)."""
        ...

    def wait_event_s(self, event: threading.Event, timeout_s: float) -> bool:
        """Block until ``event`` is set or ``timeout_s`` of this clock's time passed.

        Returns:
            True if the event was set (it is left set; the caller clears it).
        """
        ...


class MonotonicClock:
    """The real clock: ``time.monotonic``, ``time.time`` and ``time.sleep``."""

    def monotonic_s(self) -> float:
        """Seconds from ``time.monotonic()``."""
        return time.monotonic()

    def wall_s(self) -> float:
        """UNIX seconds from ``time.time()``."""
        return time.time()

    def sleep_s(self, duration_s: float) -> None:
        """Sleep for ``duration_s`` real seconds; negative durations return at once."""
        if duration_s > 0.0:
            time.sleep(duration_s)

    def wait_event_s(self, event: threading.Event, timeout_s: float) -> bool:
        """``event.wait(timeout_s)``; a negative timeout only looks."""
        return event.wait(max(timeout_s, 0.0))


class ManualClock:
    """A clock that moves only when told to; for tests and simulations.

    Both readings advance together: ``wall_s() - monotonic_s()`` is constant. ``sleep_s``
    advances the clock by the requested duration and returns at once (trio's "autojump"), so a
    ``RateLoop`` driven by it runs as fast as the CPU allows and its ticks are exact.

    Not thread-safe: drive it from one thread.

    Args:
        start_monotonic_s: initial ``monotonic_s()`` reading [s].
        start_wall_s: initial ``wall_s()`` reading [UNIX s].
    """

    def __init__(self, start_monotonic_s: float = 0.0, start_wall_s: float = 1.7e9) -> None:
        _check_finite("start_monotonic_s", start_monotonic_s)
        _check_finite("start_wall_s", start_wall_s)
        self._monotonic_s = float(start_monotonic_s)
        self._wall_offset_s = float(start_wall_s) - float(start_monotonic_s)
        self.slept_s = 0.0
        """Total time spent in ``sleep_s`` [s]: lets a test see how long a loop waited."""

    def monotonic_s(self) -> float:
        """The current manual monotonic reading [s]."""
        return self._monotonic_s

    def wall_s(self) -> float:
        """The current manual wall reading [UNIX s]."""
        return self._monotonic_s + self._wall_offset_s

    def sleep_s(self, duration_s: float) -> None:
        """Advance the clock by ``duration_s`` (if positive) and return immediately."""
        if duration_s > 0.0:
            self._monotonic_s += duration_s
            self.slept_s += duration_s

    def wait_event_s(self, event: threading.Event, timeout_s: float) -> bool:
        """True at once if ``event`` is set; otherwise sleep the whole timeout and say False.

        (Nothing can set the event while a single-threaded test waits, so this is exact.)
        """
        if event.is_set():
            return True
        self.sleep_s(timeout_s)
        return event.is_set()

    def advance(self, dt_s: float) -> None:
        """Move time forward by ``dt_s`` >= 0 seconds, as work done between ticks would.

        Raises:
            ValueError: ``dt_s`` is negative or not finite (a monotonic clock cannot go back).
        """
        _check_finite("dt_s", dt_s)
        if dt_s < 0.0:
            raise ValueError(f"dt_s must be >= 0 (a monotonic clock cannot go back); got {dt_s}")
        self._monotonic_s += dt_s


class RateLoop:
    """Fixed-rate ticks without drift: ``t0, t0 + T, t0 + 2T, ...`` with T = 1 / ``rate_hz``.

    Use::

        loop = RateLoop(rate_hz=20.0, clock=clock)
        while running:
            tick_s = loop.wait_next()
            agent.tick(tick_s)

    Args:
        rate_hz: tick rate [Hz], finite and > 0.
        clock: the clock to read and sleep on.

    Raises:
        ValueError: ``rate_hz`` is not a finite number > 0.
    """

    def __init__(self, rate_hz: float, clock: Clock) -> None:
        _check_finite("rate_hz", rate_hz)
        if rate_hz <= 0.0:
            raise ValueError(f"rate_hz must be > 0; got {rate_hz}")
        self.rate_hz = float(rate_hz)
        """Tick rate [Hz]."""
        self.period_s = 1.0 / self.rate_hz
        """Tick period [s]."""
        self._clock = clock
        self._t0_s: float | None = None
        self._index = -1
        self.ticks = 0
        """Ticks returned by ``wait_next`` so far."""
        self.late_ticks = 0
        """Times the caller was more than one period behind and the loop skipped ahead."""
        self.skipped_ticks = 0
        """Scheduled ticks never returned because the loop skipped over them."""

    def deadline_s(self, index: int) -> float:
        """The scheduled monotonic time [s] of tick ``index`` (0 is the first ``wait_next``).

        Raises:
            RuntimeError: ``wait_next`` has not been called yet, so there is no schedule.
        """
        if self._t0_s is None:
            raise RuntimeError("RateLoop has no schedule until the first wait_next()")
        return self._t0_s + index * self.period_s

    def wait_next(self) -> float:
        """Sleep until the next tick and return its scheduled monotonic time [s].

        The first call returns at once and anchors the schedule there. If the caller is more
        than one period late for the next tick, the loop returns the latest tick already due
        (without sleeping), increments ``late_ticks`` once, and adds the ticks it passed over
        to ``skipped_ticks``; it keeps the original grid, so later ticks stay on schedule.

        Returns:
            The scheduled time of this tick, on the clock's monotonic scale [s].
        """
        now_s = self._clock.monotonic_s()
        if self._t0_s is None:
            self._t0_s = now_s
            self._index = 0
            self.ticks = 1
            return now_s
        index = self._index + 1
        deadline_s = self._t0_s + index * self.period_s
        if now_s - deadline_s > self.period_s:
            # The latest tick at or before now; the max() guards the float edge where the
            # division lands just below an integer.
            latest = max(index + 1, math.floor((now_s - self._t0_s) / self.period_s))
            while self._t0_s + latest * self.period_s > now_s:
                latest -= 1
            self.late_ticks += 1
            self.skipped_ticks += latest - index
            index = latest
            deadline_s = self._t0_s + index * self.period_s
        else:
            # time.sleep may wake a hair early against time.monotonic; loop until due.
            while now_s < deadline_s:
                self._clock.sleep_s(deadline_s - now_s)
                now_s = self._clock.monotonic_s()
        self._index = index
        self.ticks += 1
        return deadline_s

    def wait_next_or(self, wake: threading.Event) -> float | None:
        """Like ``wait_next``, but return None early when ``wake`` is set (clearing it).

        A due tick always wins over the event, so a flood of wake-ups cannot starve the fixed-rate
        ticks; the event stays set for the next call then.

        Returns:
            The scheduled time of the tick that is due, or None: woken before it.
        """
        if self._t0_s is None:
            return self.wait_next()
        deadline_s = self._t0_s + (self._index + 1) * self.period_s
        now_s = self._clock.monotonic_s()
        while now_s < deadline_s:
            if self._clock.wait_event_s(wake, deadline_s - now_s):
                wake.clear()
                return None
            now_s = self._clock.monotonic_s()
        return self.wait_next()


def _check_finite(name: str, value: float) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is a finite real number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number; got {value!r}")
