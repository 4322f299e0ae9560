"""The control law on cases worked out by hand (eqs. 2, 5, 6, 9, 10 and the guards)."""

from __future__ import annotations

import numpy as np
import pytest

from swarmlink.control.law import ALTITUDE_HOLD_GAIN_PER_S, LawParams, compute_command, initial_blend
from swarmlink.control.obstacles import empty_spheres, obstacle_spheres, rim_hits

PARAMS = LawParams(max_speed_m_s=1.0, trigger_distance_m=3.0, blend_rate_per_s=3.0)


def command(flow, pos, params=PARAMS, spheres=None, yaw=None, blend=None, dt=0.05):
    flow = np.atleast_2d(np.asarray(flow, float))
    pos = np.atleast_2d(np.asarray(pos, float))
    n = len(flow)
    return compute_command(
        flow, pos, np.zeros(n) if yaw is None else np.asarray(yaw, float),
        initial_blend(n) if blend is None else blend,
        empty_spheres() if spheres is None else spheres, params, dt,
    )


def test_small_flow_is_flown_as_is():
    cmd = command([[0.3, -0.4, 0.1]], [[0, 0, -5]])
    np.testing.assert_allclose(cmd.vel_ned_m_s, [[0.3, -0.4, 0.1]])


def test_large_flow_is_saturated_along_its_direction():
    cmd = command([[3.0, 4.0, 0.0]], [[0, 0, -5]])
    np.testing.assert_allclose(cmd.vel_ned_m_s, [[0.6, 0.8, 0.0]])


def test_zero_flow_gives_zero_velocity():
    cmd = command([[0.0, 0.0, 0.0]], [[0, 0, -5]])
    np.testing.assert_array_equal(cmd.vel_ned_m_s, [[0.0, 0.0, 0.0]])


def test_rim_bearing_is_the_tangent_on_the_flows_side():
    center = np.array([[5.0, 0.0, 0.0]])
    spheres = obstacle_spheres(1, center, [1.5], margin_m=0.5)  # inflated R = 2
    direction = np.array([[1.0, 0.1, 0.0]])
    hits = rim_hits(np.zeros((1, 3)), direction, spheres, 4.0)
    assert hits.ahead[0]
    h_d = hits.rim_bearing[0]
    alpha = np.arcsin(2.0 / 5.0)
    assert np.linalg.norm(h_d) == pytest.approx(1.0)
    assert np.arccos(h_d[0]) == pytest.approx(alpha)      # angle to the centre direction
    assert h_d[1] > 0 and h_d[2] == pytest.approx(0.0)    # on the flow's side, in its plane


def test_heading_straight_at_the_centre_turns_right():
    spheres = obstacle_spheres(1, [[4.0, 0.0, -5.0]], [1.0], margin_m=0.5)
    hits = rim_hits(np.array([[0.0, 0.0, -5.0]]), np.array([[1.0, 0.0, 0.0]]), spheres, 3.0)
    assert hits.ahead[0]
    assert hits.rim_bearing[0][1] > 0  # east when heading north


def test_obstacle_out_of_reach_or_off_the_line_is_not_ahead():
    spheres = obstacle_spheres(2, [[10.0, 0.0, 0.0]], [1.0], margin_m=0.5)
    pos = np.array([[0.0, 0.0, 0.0], [7.0, 0.0, 0.0]])
    hits = rim_hits(pos, np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), spheres, 3.0)
    assert not hits.ahead.any()  # too far; within reach but flying past


def test_blend_decays_at_blend_rate_and_bends_the_velocity_toward_the_rim():
    spheres = obstacle_spheres(1, [[3.0, 0.2, 0.0]], [1.0], margin_m=0.5)
    pos = np.zeros((1, 3))
    flow = np.array([[0.8, 0.0, 0.0]])
    cmd = command(flow, pos, spheres=spheres, dt=0.1)
    assert cmd.avoiding[0]
    assert cmd.blend[0] == pytest.approx(np.exp(-3.0 * 0.1))
    later = command(flow, pos, spheres=spheres, blend=cmd.blend, dt=0.1)
    assert later.blend[0] == pytest.approx(np.exp(-3.0 * 0.2))
    v = later.vel_ned_m_s[0]
    assert v[1] < 0  # bends west of the obstacle centre, which lies a little east
    assert v @ flow[0] > 0  # still within 90 deg of f (Theorem 1(b))
    away = command([[-0.8, 0.0, 0.0]], pos, spheres=spheres, blend=later.blend, dt=0.1)
    assert not away.avoiding[0]
    assert away.blend[0] == pytest.approx(1 - (1 - later.blend[0]) * np.exp(-0.3))
    np.testing.assert_allclose(away.vel_ned_m_s, [[-0.8, 0.0, 0.0]])


def test_inside_the_margin_no_velocity_points_inward():
    spheres = obstacle_spheres(1, [[1.8, 0.0, 0.0]], [1.5], margin_m=0.5)  # 0.3 m into margin
    cmd = command([[1.0, 0.3, 0.0]], np.zeros((1, 3)), spheres=spheres)
    v = cmd.vel_ned_m_s[0]
    assert v[0] <= 1e-12  # no component toward the centre (north)
    assert v @ np.array([1.0, 0.3, 0.0]) >= 0


def test_planar_missions_hold_the_plane_altitude():
    params = LawParams(1.0, 3.0, 3.0, plane_down_m=-5.0)
    cmd = command([[0.2, 0.0, 0.7]], [[0.0, 0.0, -4.8]], params=params)
    vel = cmd.vel_ned_m_s[0]
    assert vel[2] == pytest.approx(ALTITUDE_HOLD_GAIN_PER_S * -0.2)
    assert vel[0] == pytest.approx(0.2)  # the flow's own vertical part is ignored


def test_planar_speed_budget_includes_the_altitude_hold():
    params = LawParams(1.0, 3.0, 3.0, plane_down_m=-5.0)
    cmd = command([[5.0, 0.0, 0.0]], [[0.0, 0.0, -4.4]], params=params)
    assert np.linalg.norm(cmd.vel_ned_m_s[0]) == pytest.approx(1.0)


UNI = LawParams(1.0, 3.0, 3.0, unicycle=True, max_yaw_rate_rad_s=0.5)


def test_unicycle_speed_and_yaw_rate_are_eqs_9_and_10():
    yaw = 0.3
    f = np.array([0.4, 0.2, 0.0])
    cmd = command([f], [[0, 0, -5]], params=UNI, yaw=[yaw])
    h = np.array([np.cos(yaw), np.sin(yaw), 0])
    h_perp = np.array([-np.sin(yaw), np.cos(yaw), 0])
    assert cmd.forward_speed_m_s[0] == pytest.approx(h @ f)
    assert cmd.yaw_rate_rad_s[0] == pytest.approx(h_perp @ f)
    np.testing.assert_allclose(cmd.vel_ned_m_s[0], (h @ f) * h)


def test_unicycle_saturates_both_speed_and_yaw_rate():
    cmd = command([[-3.0, 4.0, 0.0]], [[0, 0, -5]], params=UNI, yaw=[0.0])
    assert cmd.forward_speed_m_s[0] == pytest.approx(-1.0)  # backwards, at the limit
    assert cmd.yaw_rate_rad_s[0] == pytest.approx(0.5)


def test_unicycle_does_not_drive_into_an_obstacle_ahead():
    spheres = obstacle_spheres(1, [[2.5, 0.0, -5.0]], [1.0], margin_m=0.5)
    cmd = command([[1.0, 0.0, 0.0]], [[0, 0, -5]], params=UNI, spheres=spheres, yaw=[0.0])
    assert cmd.forward_speed_m_s[0] == 0.0
    assert cmd.yaw_rate_rad_s[0] != 0.0  # it turns toward the rim instead
