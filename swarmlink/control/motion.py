"""How a vehicle is really moving, from the positions it reports.

PX4's reported velocity can be turned from the vehicle's true motion by its heading error
(measured on PX4 SITL SIH: 10-28 deg median, 47 deg at the 90th percentile, while the motion
of its GNSS-corrected position estimate stays within a few degrees of the truth), so the
guard and the approach cap (``law.py``) read the motion of the position estimate instead.

Rules: pure numpy, no I/O; times come in with the samples.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import numpy.typing as npt

__all__ = ["PositionMotion", "VelocityBias"]

FloatArray = npt.NDArray[np.float64]


class PositionMotion:
    """Velocity as the slope of the reported positions over the last ``window_s``.

    A window of a few tenths of a second averages the estimate's noise (about 0.01 m per
    sample on PX4) down to a few cm/s and lags the motion by half the window.
    """

    def __init__(self, window_s: float = 0.3, min_span_s: float = 0.1) -> None:
        self.window_s = window_s
        self.min_span_s = min_span_s
        self._samples: deque[tuple[float, FloatArray]] = deque()

    def add(self, time_s: float, pos_ned_m: FloatArray) -> None:
        """One reported position (a repeat of the last time is ignored)."""
        if self._samples and time_s <= self._samples[-1][0]:
            return
        self._samples.append((time_s, np.array(pos_ned_m, dtype=np.float64)))
        while len(self._samples) > 2 and time_s - self._samples[1][0] >= self.window_s:
            self._samples.popleft()

    def clear(self) -> None:
        self._samples.clear()

    def velocity(self) -> FloatArray | None:
        """[m/s; NED] the positions' motion, or None while they span less than ``min_span_s``."""
        if len(self._samples) < 2:
            return None
        (t0, p0), (t1, p1) = self._samples[0], self._samples[-1]
        if t1 - t0 < self.min_span_s:
            return None
        return (p1 - p0) / (t1 - t0)


class VelocityBias:
    """How far the reported velocity is off the motion of the reported positions, smoothed.

    PX4's velocity estimate and its GNSS-corrected position estimate disagree: on PX4 SITL SIH
    by 0.2-0.4 m/s (median over whole flights), 0.6-0.9 m/s at the 95th percentile, for
    seconds at a time, and the positions' motion is the one that agrees with the truth. PX4's
    velocity loop flies its velocity estimate to the setpoint, so a vehicle really moves at
    (setpoint - bias): adding the bias to the setpoint makes it move at the setpoint.

    The bias is the mean reported velocity over a window less the positions' slope over the
    same window (so a vehicle that accelerates shows none), smoothed with ``time_constant_s``,
    less ``noise_floor_m_s`` in norm (what telemetry that is exact still shows: its receipt
    times jitter by milliseconds, which on a 0.5 s window reads as a few mm/s, and a 1 cm
    position noise as a few cm/s) and at most ``max_m_s``.
    """

    def __init__(self, window_s: float = 0.5, time_constant_s: float = 1.0,
                 max_m_s: float = 0.6, noise_floor_m_s: float = 0.05) -> None:
        self.window_s = window_s
        self.time_constant_s = time_constant_s
        self.max_m_s = max_m_s
        self.noise_floor_m_s = noise_floor_m_s
        self._samples: deque[tuple[float, FloatArray, FloatArray]] = deque()
        self._bias = np.zeros(3)
        self._bias_s: float | None = None

    def add(self, time_s: float, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray) -> None:
        """One telemetry sample (a repeat of the last time is ignored)."""
        if self._samples and time_s <= self._samples[-1][0]:
            return
        self._samples.append((time_s, np.array(pos_ned_m, dtype=np.float64),
                              np.array(vel_ned_m_s, dtype=np.float64)))
        while len(self._samples) > 2 and time_s - self._samples[1][0] >= self.window_s:
            self._samples.popleft()
        t0, p0, _ = self._samples[0]
        span_s = time_s - t0
        if span_s < 0.5 * self.window_s:
            return
        times = np.array([s[0] for s in self._samples])
        vels = np.array([s[2] for s in self._samples])
        mean_vel = np.trapezoid(vels, times, axis=0) / span_s
        raw = mean_vel - (self._samples[-1][1] - p0) / span_s
        if self._bias_s is None:
            self._bias = raw
        else:
            alpha = 1.0 - np.exp(-(time_s - self._bias_s) / self.time_constant_s)
            self._bias = self._bias + alpha * (raw - self._bias)
        self._bias_s = time_s

    def bias(self) -> FloatArray:
        """[m/s; NED] reported velocity minus true motion, as best known (zeros at first)."""
        norm = float(np.linalg.norm(self._bias))
        if norm <= self.noise_floor_m_s:
            return np.zeros(3)
        return self._bias * (min(norm - self.noise_floor_m_s, self.max_m_s) / norm)
