"""Truth files: reading them and the true safety figures of a run's summary."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from swarmlink.truth import read_truth, truth_breach, truth_safety


def line(t, sysid, n, e, d, armed=True, landed=False):
    return json.dumps({"t": t, "sysid": sysid, "north": n, "east": e, "down": d, "v_north": 0.0,
                       "v_east": 0.0, "v_down": 0.0, "yaw": 0.0, "mode": "OFFBOARD",
                       "armed": armed, "landed": landed})


def write(path, rows, tail=""):
    path.write_text("\n".join(rows) + "\n" + tail)
    return path


def test_tracks_are_read_in_time_order_skipping_what_is_not_a_state(tmp_path):
    path = write(tmp_path / "t.jsonl", [
        line(0.2, 1, 1.0, 0.0, -5.0), line(0.1, 1, 0.0, 0.0, -5.0), "not json",
        json.dumps({"t": 0.3, "sysid": 1}), line(0.1, 2, 0.0, 9.0, -5.0, armed=False, landed=True),
    ], tail='{"t": 0.4, "sysid": 1, "nor')  # a line still being written
    tracks = read_truth(path)
    assert sorted(tracks) == [1, 2]
    np.testing.assert_allclose(tracks[1].times_s, [0.1, 0.2])
    np.testing.assert_allclose(tracks[1].pos_ned_m[:, 0], [0.0, 1.0])
    assert tracks[2].landed.tolist() == [True] and tracks[2].armed.tolist() == [False]
    assert read_truth(tmp_path / "missing.jsonl") == {}


def test_the_closest_pair_is_found_between_samples_taken_at_different_times(tmp_path):
    # Two vehicles cross head-on along north at 1 m/s, 1 m apart east; vehicle 2 is sampled
    # half a period later than vehicle 1 (as two SIH instances are).
    rows = []
    for i in range(41):
        t = i * 0.1
        rows.append(line(round(t, 3), 1, -2.0 + t, 0.0, -5.0))
        rows.append(line(round(t + 0.05, 3), 2, 2.0 - (t + 0.05), 1.0, -5.0))
    got = truth_safety(read_truth(write(tmp_path / "t.jsonl", rows)), [1, 2],
                       np.array([[0.0, 10.0, -5.0]]), np.array([2.0]))
    assert got["min_inter_agent_distance"] == pytest.approx(1.0, abs=0.01)
    # Vehicle 2 passes the obstacle's centre 9 m off (its samples come within 5 cm of abeam).
    assert got["min_obstacle_clearance"] == pytest.approx(7.0, abs=1e-3)
    assert got["samples"] == 82


def test_a_vehicle_missing_from_the_file_makes_the_figures_unknown(tmp_path):
    tracks = read_truth(write(tmp_path / "t.jsonl", [line(0.0, 1, 0, 0, -5), line(0.1, 1, 0, 0, -5)]))
    got = truth_safety(tracks, [1, 2], np.zeros((1, 3)), np.array([1.0]))
    assert got == {"min_obstacle_clearance": None, "min_inter_agent_distance": None, "samples": 2}


def test_without_obstacles_only_the_pair_is_given(tmp_path):
    tracks = read_truth(write(tmp_path / "t.jsonl", [line(0.0, 1, 0, 0, -5), line(0.0, 2, 3, 4, -5)]))
    got = truth_safety(tracks, [1, 2], np.zeros((0, 3)), np.zeros(0))
    assert got["min_obstacle_clearance"] is None
    assert math.isclose(got["min_inter_agent_distance"], 5.0)


def test_a_breach_of_an_obstacle_or_of_agent_radius_on_the_truth_is_named():
    clear = {"min_obstacle_clearance": 0.4, "min_inter_agent_distance": 1.5, "samples": 10}
    assert truth_breach(clear, agent_radius_m=1.0) is None
    assert truth_breach(None, agent_radius_m=1.0) is None  # no truth (vehicles out there)
    inside = truth_breach(dict(clear, min_obstacle_clearance=-0.32), agent_radius_m=0.0)
    assert inside is not None and "0.32 m inside an obstacle" in inside and "avoidance.margin" in inside
    close = truth_breach(dict(clear, min_inter_agent_distance=0.8), agent_radius_m=1.0)
    assert close is not None and "within 0.80 m" in close and "agent_radius 1 m" in close
    # Without agent_radius vehicles are not kept apart by the law: nothing to breach.
    assert truth_breach(dict(clear, min_inter_agent_distance=0.1), agent_radius_m=0.0) is None
    # Figures the truth could not give (a vehicle without truth) are no breach.
    assert truth_breach({"min_obstacle_clearance": None, "min_inter_agent_distance": None,
                         "samples": 0}, agent_radius_m=1.0) is None


def test_the_estimate_error_is_the_believed_position_against_the_truth_at_its_time(tmp_path):
    from swarmlink.flight_log import FLIGHT_LOG_COLUMNS, read_positions
    from swarmlink.truth import estimate_error, estimate_warning

    # The truth flies north at 1 m/s from t = 0 (25 Hz); the agent believed it 0.4 m east and
    # 0.9 m lower than it was, sampling at other instants than the truth (20 Hz, offset).
    truth = write(tmp_path / "t.jsonl", [line(0.04 * k, 1, 0.04 * k, 0.0, -5.0) for k in range(251)])
    log = tmp_path / "flight-r1.csv"
    rows = [",".join(FLIGHT_LOG_COLUMNS)]
    for k in range(180):
        t = 0.013 + 0.05 * k
        rows.append(",".join([f"{t:.3f}", "formation", f"{t:.4f}", "0.4000", "-4.1000"]
                             + ["0"] * (len(FLIGHT_LOG_COLUMNS) - 5)))
    rows.append("9.1,formation,9.1")  # a torn last line
    log.write_text("\n".join(rows) + "\n")
    times, believed = read_positions(log)
    assert len(times) == 180 and believed.shape == (180, 3)
    e = estimate_error(read_truth(truth)[1], times, believed)
    assert e["samples"] == 180
    assert e["horizontal_p99"] == pytest.approx(0.4, abs=2e-3)
    assert e["vertical_max"] == pytest.approx(0.9, abs=2e-3)
    # Estimates outside the truth's time span are not judged; none at all: None.
    assert estimate_error(read_truth(truth)[1], times + 100.0, believed) is None
    assert read_positions(tmp_path / "none.csv")[0].shape == (0,)

    # The warning names the vehicle, the axis and what to set; the vertical counts in 3-D only.
    errors = {"r1": e, "r2": None}
    said = estimate_warning(errors, 0.3, planar=False)
    assert "r1's position estimate was 0.90 m off vertically" in said
    assert "set position_error to at least 0.9 m" not in said
    assert "vertical_position_error to at least 0.9 m" in said
    said = estimate_warning(errors, 0.3, planar=True)
    assert "0.40 m off horizontally" in said and "position_error to at least 0.4 m" in said
    assert estimate_warning(errors, 0.5, planar=True) is None
    just_over = {"r1": {**e, "horizontal_p99": 0.753}}
    assert "was 0.753 m off horizontally" in estimate_warning(just_over, 0.75, planar=True)
    assert estimate_warning(errors, 0.5, vertical_position_error_m=1.0, planar=False) is None
