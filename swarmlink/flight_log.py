"""One agent's flight log: what it believed and what it commanded, tick by tick, as CSV.

The run's truth file says where each vehicle really was; this says why it went there: the
position the law used, the velocity the vehicle reported, the motion of its positions (what
the guard reads, control/motion.py), the velocity commanded, the blend c_i, whether a sphere
was ahead, the agent's share of V, and the velocity estimate's bias added to the setpoint
(``control.velocity_bias_correction``: the setpoint sent is cmd + bias). ``swarmlink run`` writes one per vehicle into its run folder (``flight-<id>.csv``),
with ``t`` on the truth file's clock (s since the launch), so the two line up.

Rules: a file, written from the agent's thread; a failing disk never stops the flight (the log
stops, once, with a warning).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TextIO

import numpy as np
import numpy.typing as npt

__all__ = ["FLIGHT_LOG_COLUMNS", "FlightLog", "read_positions"]

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

FLIGHT_LOG_COLUMNS = (
    "t", "phase", "north", "east", "down", "v_north", "v_east", "v_down",
    "m_north", "m_east", "m_down", "cmd_north", "cmd_east", "cmd_down", "blend", "avoiding",
    "V_share", "bias_north", "bias_east", "bias_down",
)

_FLUSH_EVERY = 20


class FlightLog:
    """Rows of ``FLIGHT_LOG_COLUMNS``; ``t`` = monotonic time minus ``epoch_s``."""

    def __init__(self, path: Path, epoch_s: float) -> None:
        self.path = path
        self.epoch_s = epoch_s
        self._file: TextIO | None = None
        self._rows = 0
        self._failed = False

    def row(self, now_s: float, phase: str, pos: FloatArray, reported_vel: FloatArray,
            motion: FloatArray | None, command: FloatArray, blend: float, avoiding: bool,
            v_share: float, velocity_bias: FloatArray) -> None:
        if self._failed:
            return
        m = ("", "", "") if motion is None else tuple(f"{x:.4f}" for x in motion.tolist())
        fields = (f"{now_s - self.epoch_s:.3f}", phase,
                  *(f"{x:.4f}" for x in pos.tolist()), *(f"{x:.4f}" for x in reported_vel.tolist()),
                  *m, *(f"{x:.4f}" for x in command.tolist()), f"{blend:.4f}", str(int(avoiding)),
                  f"{v_share:.6g}", *(f"{x:.4f}" for x in velocity_bias.tolist()))
        try:
            if self._file is None:
                # Appended: an agent started again over the same vehicle goes on in one file.
                self._file = open(self.path, "a", encoding="utf-8")
                if self._file.tell() == 0:
                    self._file.write(",".join(FLIGHT_LOG_COLUMNS) + "\n")
            self._file.write(",".join(fields) + "\n")
            self._rows += 1
            if self._rows % _FLUSH_EVERY == 0:
                self._file.flush()
        except OSError as exc:
            self._failed = True
            log.warning("flight log %s: %s; no more rows are written", self.path, exc)

    def close(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError as exc:
                log.warning("flight log %s: %s", self.path, exc)
            self._file = None


def read_positions(path: Path) -> tuple[FloatArray, FloatArray]:
    """The believed positions of a flight log: ``(times_s (T,), pos_ned_m (T, 3))``, in file
    order, on the truth file's clock. Rows that do not parse (a log still being written, a
    torn last line) are skipped; a missing or unreadable file gives empty arrays."""
    times: list[float] = []
    rows: list[tuple[float, float, float]] = []
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        lines = []
    for line in lines[1:]:
        fields = line.split(",")
        if len(fields) != len(FLIGHT_LOG_COLUMNS):
            continue
        try:
            t, n, e, d = float(fields[0]), float(fields[2]), float(fields[3]), float(fields[4])
        except ValueError:
            continue
        if np.isfinite([t, n, e, d]).all():
            times.append(t)
            rows.append((n, e, d))
    return np.array(times, dtype=np.float64), np.array(rows, dtype=np.float64).reshape(-1, 3)
