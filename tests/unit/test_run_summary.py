"""The summary's figures come from the agents' own accounts, not the monitor's view alone."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmlink.agent_view import AgentView
from swarmlink.run_summary import MonitorView, agents_account, formation_time_s, held_time_s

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
