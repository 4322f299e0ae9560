"""The summary's figures come from the agents' own accounts, not the monitor's view alone."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmlink.agent_view import AgentView
from swarmlink.run_summary import (
    MonitorView,
    agents_account,
    formation_time_s,
    held_time_s,
    late_ticks_hint,
    tick_account,
)

IDS = ("a", "b", "c")


def _blind_monitor() -> MonitorView:
    """What a monitor cut off for the whole formation saw: the starts, nothing in formation."""
    return MonitorView(final_pos_ned_m=None, final_v=math.nan, last_v=290.7, clearance_m=3.72,
                       min_pair_m=9.0)


def _line(pos: list[float], share: float, clearance: float | None, separation: float,
          speed: float = 1.0) -> dict:
    return {"final_pos_ned_m": pos, "final_V_share": share, "max_speed_m_s": speed,
            "min_obstacle_clearance_m": clearance, "min_separation_m": separation}


def test_a_blind_monitor_does_not_decide_the_figures() -> None:
    lines = {"a": _line([0.0, 0.0, -5.0], 0.001, 0.50, 3.37),
             "b": _line([0.0, 4.0, -5.0], 0.002, 1.20, 3.37),
             "c": _line([0.0, 8.0, -5.0], 0.003, None, 4.00, speed=1.2)}
    account = agents_account(IDS, lines, _blind_monitor())
    assert account.max_speed_m_s == pytest.approx(1.2)  # the monitor saw no formation flight
    assert account.final_v == pytest.approx(0.006)
    assert account.final_positions == {"a": [0.0, 0.0, -5.0], "b": [0.0, 4.0, -5.0],
                                       "c": [0.0, 8.0, -5.0]}
    assert account.clearance_m == pytest.approx(0.50)  # the least anyone saw, not the monitor's 3.72
    assert account.separation_m == pytest.approx(3.37)


def test_an_agent_without_a_line_is_filled_in_from_the_monitor() -> None:
    lines = {"a": _line([1.0, 2.0, -5.0], 0.001, 0.8, 3.0), "b": _line([0.0, 4.0, -5.0], 0.002, 0.9, 3.0)}
    monitor = MonitorView(final_pos_ned_m=np.array([[9.0, 9.0, -5.0], [9.0, 9.0, -5.0], [7.0, 8.0, -5.0]]),
                          final_v=0.5, last_v=0.6, clearance_m=0.3, min_pair_m=2.5)
    account = agents_account(IDS, lines, monitor)
    assert account.final_positions["a"] == [1.0, 2.0, -5.0]
    assert account.final_positions["c"] == [7.0, 8.0, -5.0]
    assert account.final_v == 0.5  # c's share is unknown: the monitor's V, not a partial sum
    assert account.clearance_m == pytest.approx(0.3) and account.separation_m == pytest.approx(2.5)


def test_a_malformed_line_counts_as_missing() -> None:
    lines = {vid: {"final_pos_ned_m": ["x", 1, 2], "final_V_share": float("nan"),
                   "min_obstacle_clearance_m": True, "min_separation_m": "near"} for vid in IDS}
    account = agents_account(IDS, lines, _blind_monitor())
    assert account.final_positions == {}
    assert account.final_v == 290.7
    assert account.clearance_m == pytest.approx(3.72) and account.separation_m == pytest.approx(9.0)


def test_time_runs_from_the_first_formation_entry_to_the_last_convergence() -> None:
    entered = {"a": {"formation": 10.0, "converged": 21.0},
               "b": {"formation": 10.05, "converged": 22.5},
               "c": {"formation": 30.0, "converged": 35.0}}  # restarted: its entries came later
    assert formation_time_s(entered, monitor_formation_last_s=None) == pytest.approx(25.0)


def test_held_time_runs_to_the_last_vehicles_last_convergence() -> None:
    entered = {"a": {"formation": 10.0, "converged": 21.0},
               "b": {"formation": 10.05, "converged": 22.5}}
    # b lost the hold's band and converged again at 40 s; a's last entry is not on record.
    last = {"b": {"formation": 30.0, "converged": 40.0}}
    assert formation_time_s(entered, monitor_formation_last_s=None) == pytest.approx(12.5)
    assert held_time_s(entered, last) == pytest.approx(30.0)
    assert held_time_s(entered, {}) == pytest.approx(12.5)  # nobody rang: the same time
    # No convergence that held, without every vehicle converged.
    assert held_time_s({**entered, "c": {"formation": 10.0, "landing": 50.0}}, last) is None


def test_without_convergence_time_runs_to_the_first_landing() -> None:
    entered = {"a": {"formation": 10.0, "landing": 40.0}, "b": {"formation": 10.0},
               "c": {"formation": 10.0, "converged": 20.0}}
    assert formation_time_s(entered, monitor_formation_last_s=99.0) == pytest.approx(30.0)
    assert formation_time_s({"a": {"formation": 10.0}}, monitor_formation_last_s=14.5) == 4.5
    assert formation_time_s({"a": {"connect": 0.0}}, monitor_formation_last_s=None) == 0.0


def test_agent_view_measures_to_true_surfaces_and_names_the_closest() -> None:
    view = AgentView([[10.0, 0.0, -5.0]], [2.0])
    view.own_position(np.array([0.0, 0.0, -5.0]))
    view.own_position(np.array([7.5, 0.0, -5.0]))
    view.others(np.array([7.5, 0.0, -5.0]), ("b", "c"),
                np.array([[7.5, 3.0, -5.0], [7.5, -1.5, -5.0]]))
    view.formation_step(np.array([7.5, 0.0, -5.0]), 0.25, np.array([0.6, 0.8, 0.0]))
    view.formation_step(np.array([7.5, 0.0, -5.0]), 0.25, np.array([0.3, 0.0, 0.0]))
    fields = view.exit_fields()
    assert fields["min_obstacle_clearance_m"] == pytest.approx(0.5)
    assert fields["min_separation_m"] == pytest.approx(1.5)
    assert fields["closest_vehicle"] == "c"
    assert fields["final_pos_ned_m"] == [7.5, 0.0, -5.0] and fields["final_V_share"] == 0.25
    assert fields["max_speed_m_s"] == pytest.approx(1.0)


def test_agent_view_without_obstacles_or_others_says_none() -> None:
    view = AgentView(np.zeros((0, 3)), np.zeros(0))
    view.own_position(np.array([0.0, 0.0, -5.0]))
    view.others(np.array([0.0, 0.0, -5.0]), (), np.zeros((0, 3)))
    fields = view.exit_fields()
    assert fields["min_obstacle_clearance_m"] is None and fields["min_separation_m"] is None
    assert fields["final_pos_ned_m"] is None and fields["final_V_share"] is None
    assert fields["max_speed_m_s"] is None


def _ticks(ticks: int, late: int, formation: tuple[int, int], worst_ms: float) -> dict:
    return {"ticks": ticks, "late_ticks": late, "worst_tick_ms": worst_ms,
            "phase_ticks": {"takeoff": ticks - formation[0], "formation": formation[0]},
            "phase_late_ticks": {"takeoff": late - formation[1], "formation": formation[1]}}


def test_the_tick_account_sums_every_agent_and_names_the_one_most_often_late() -> None:
    lines = {"a": _ticks(1000, 2, (600, 1), 80.0), "b": _ticks(500, 50, (300, 49), 40.0),
             "c": {**_ticks(800, 0, (500, 0), 20.0), "phase_ticks": {"converged": 10, "holding": 5},
                   "phase_late_ticks": "bad"}}
    account = tick_account(lines)
    assert account == {"ticks": 2300, "late": 52, "formation_ticks": 915, "formation_late": 50,
                       "worst_ms": 80.0, "most_late": {"vehicle": "b", "ticks": 500, "late": 50}}
    assert tick_account({}) is None
    assert tick_account({"a": _ticks(10, 0, (5, 0), 1.0)})["most_late"] is None


def test_a_failed_run_whose_ticks_ran_late_says_the_machine_was_short_of_cpu() -> None:
    kept_up = tick_account({"a": _ticks(1000, 5, (600, 3), 120.0)})
    assert late_ticks_hint(kept_up, 3, 20.0, may_share_processes=True) is None
    late = tick_account({"a": _ticks(1000, 5, (600, 3), 120.0), "b": _ticks(1000, 60, (600, 59), 90.0)})
    hint = late_ticks_hint(late, 30, 20.0, may_share_processes=True)
    assert hint is not None and hint.startswith(
        "the agents fell behind their 20 Hz control ticks (3.2 % late, 5.2 % in formation "
        "flight, most on b: 60 of 1000; the slowest that ran ended 120 ms after it was due)")
    assert "fly fewer than 30 vehicles" in hint and hint.endswith("(--vehicles-per-process 10)")
    assert "--vehicles-per-process" not in late_ticks_hint(late, 30, 20.0, may_share_processes=False)
    # One tick near PX4's offboard-loss timeout is enough, however few were late.
    slow = tick_account({"a": _ticks(1000, 1, (600, 1), 650.0)})
    assert "ended 650 ms after it was due" in late_ticks_hint(slow, 3, 20.0, may_share_processes=False)
