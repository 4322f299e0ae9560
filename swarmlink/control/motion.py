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

__all__ = ["PositionMotion"]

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
