"""The approach cap and the guard's push-back (control/law.py), and the motion estimate they
read (control/motion.py), on cases worked out by hand and on a lagging vehicle."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarmlink.control.law import (LawParams, approach_reach_m, approach_speed_cap,
                                   compute_command, initial_blend)
from swarmlink.control.motion import PositionMotion
from swarmlink.control.obstacles import agent_spheres, obstacle_spheres

CAPPED = LawParams(max_speed_m_s=1.0, trigger_distance_m=3.0, blend_rate_per_s=3.0,
                   response_time_s=0.6, position_error_m=0.3, period_s=0.05)
PAPER = LawParams(max_speed_m_s=1.0, trigger_distance_m=3.0, blend_rate_per_s=3.0)
HORIZON_S = 4.0 * (0.6 + 0.05)


def one(flow, pos, spheres, params=CAPPED, actual=None, blend=None, commanded=None):
    return compute_command(np.array([flow], float), np.array([pos], float), np.zeros(1),
                           initial_blend(1) if blend is None else blend, spheres, params, 0.05,
                           None if actual is None else np.array([actual], float),
                           vel_commanded_ned=None if commanded is None else np.array([commanded], float))


def test_speed_toward_a_sphere_is_capped_by_the_room_left():
    # True radius 1 at x = 3: the surface is 2 m ahead, the room 2 - 0.3 m; the flow points
    # straight at the centre, beyond the trigger distance of the inflated sphere (1.5 m).
    spheres = obstacle_spheres(1, [[3.0, 0.0, -5.0]], [1.0], margin_m=0.5)
    far = one([5.0, 0.0, 0.0], [-2.0, 0.0, -5.0], spheres)  # 4 m of surface: above the cap
    np.testing.assert_allclose(far.vel_ned_m_s[0], [1.0, 0.0, 0.0], atol=1e-9)
    near = one([5.0, 0.0, 0.0], [0.0, 0.0, -5.0], spheres, blend=np.ones(1))
    assert near.vel_ned_m_s[0, 0] == pytest.approx((2.0 - 0.3) / HORIZON_S, rel=1e-9)
    # The paper's law alone flies it at full speed there (its rim bearing comes later).
    assert one([5.0, 0.0, 0.0], [-0.5, 0.0, -5.0], spheres, PAPER).vel_ned_m_s[0, 0] > 0.99


def test_the_cap_leaves_motion_along_the_surface_alone():
    # Beside the sphere, moving tangentially: no component toward the centre, nothing to cap.
    spheres = obstacle_spheres(1, [[0.0, 2.0, -5.0]], [1.0], margin_m=0.5)
    cmd = one([1.0, 0.0, 0.0], [0.0, 0.0, -5.0], spheres)
    np.testing.assert_allclose(cmd.vel_ned_m_s[0], [1.0, 0.0, 0.0], atol=1e-12)


def test_what_the_present_motion_still_covers_is_taken_from_the_room():
    spheres = obstacle_spheres(1, [[3.0, 0.0, -5.0]], [1.0], margin_m=0.5)
    still = one([5.0, 0.0, 0.0], [0.0, 0.0, -5.0], spheres, actual=[0.0, 0.0, 0.0])
    rushing = one([5.0, 0.0, 0.0], [0.0, 0.0, -5.0], spheres, actual=[0.8, 0.0, 0.0])
    assert still.vel_ned_m_s[0, 0] == pytest.approx(1.7 / HORIZON_S)
    # Room 1.7 - 0.6 s * 0.8 m/s = 1.22 m, cap 1.22 / 2.6 s; the vehicle's 0.8 m/s is above it
    # by a surplus, which is pushed back: cap - (0.8 - cap).
    cap = 1.22 / HORIZON_S
    assert rushing.vel_ned_m_s[0, 0] == pytest.approx(cap - (0.8 - cap))


def test_a_vehicle_drifting_inward_inside_the_margin_is_told_to_move_out():
    # 0.3 m into the 0.5 m margin, told to go tangentially, but drifting in at 0.2 m/s.
    spheres = obstacle_spheres(1, [[1.2, 0.0, -5.0]], [1.0], margin_m=0.5)
    cmd = one([0.0, 1.0, 0.0], [0.0, 0.0, -5.0], spheres, actual=[0.2, 0.5, 0.0])
    # Out by the surplus (0.2 m/s), the whole scaled back within max_speed.
    assert cmd.vel_ned_m_s[0, 0] == pytest.approx(-0.2 / np.hypot(1.0, 0.2))
    assert cmd.vel_ned_m_s[0, 1] > 0.0  # still along the flow: f^T p' > 0
    assert np.linalg.norm(cmd.vel_ned_m_s[0]) <= 1.0


def test_the_paper_law_is_unchanged_with_no_response_time():
    spheres = obstacle_spheres(1, [[3.0, 0.0, -5.0]], [1.0], margin_m=0.5)
    off = LawParams(1.0, 3.0, 3.0, response_time_s=0.0, position_error_m=0.3)
    for pos in ([-2.0, 0.0, -5.0], [0.0, 0.4, -5.0]):
        a = one([5.0, 0.3, 0.0], pos, spheres, off, actual=[1.0, 0.0, 0.0])
        b = one([5.0, 0.3, 0.0], pos, spheres, PAPER)
        np.testing.assert_array_equal(a.vel_ned_m_s, b.vel_ned_m_s)
    assert approach_reach_m(off, moving=False) == 0.0


def test_two_vehicles_share_the_room_between_them():
    # Vehicle radius 0.7, each 0.3 m off: 4 m apart leaves (4 - 0.7 - 0.6) / 2 each.
    spheres = agent_spheres(np.array([0]), np.array([[4.0, 0.0, -5.0]]), np.array([0]), 1.2,
                            keep_out_m=0.7)
    cmd = one([5.0, 0.0, 0.0], [0.0, 0.0, -5.0], spheres)
    assert cmd.vel_ned_m_s[0, 0] == pytest.approx(1.35 / HORIZON_S)
    assert approach_reach_m(CAPPED, moving=True) == pytest.approx(2 * HORIZON_S + 0.6)
    assert approach_speed_cap(-1.0, CAPPED) == 0.0


def test_a_vehicle_pressed_against_a_neighbour_that_drifts_in_though_told_to_stop_is_pushed_out():
    # Consensus presses it toward a neighbour 2 m away (keep-out 1 m, each 0.3 m off: room
    # (2 - 1 - 0.6) / 2 = 0.2 m), and it moves in at 0.3 m/s: PX4 SITL's vehicles did so for
    # seconds, told to stop, their velocity estimates off by as much.
    spheres = agent_spheres(np.array([0]), np.array([[2.0, 0.0, -5.0]]), np.array([0]), 1.5,
                            keep_out_m=1.0)
    flow, pos, drifting = [1.0, 0.0, 0.0], [0.0, 0.0, -5.0], [0.3, 0.0, 0.0]
    cap = (0.2 - 0.6 * 0.3) / HORIZON_S
    told_to_stop = one(flow, pos, spheres, actual=drifting, commanded=[0.0, 0.0, 0.0])
    # Out by the surplus, against its flow: the clearance comes before V here.
    assert told_to_stop.vel_ned_m_s[0, 0] == pytest.approx(cap - (0.3 - cap))
    assert told_to_stop.vel_ned_m_s[0, 0] < -0.25
    # A vehicle that flies what it was told (the simulator's), or drifts within the tolerance,
    # or whose last command is unknown, is stopped instead: f^T p' >= 0 as the proof needs.
    for commanded in (drifting, [0.25, 0.0, 0.0], None):
        cmd = one(flow, pos, spheres, actual=drifting, commanded=commanded)
        np.testing.assert_array_equal(cmd.vel_ned_m_s[0], [0.0, 0.0, 0.0])


def test_a_drifting_vehicle_pushed_out_of_two_spheres_at_once_meets_both_bounds():
    # Two neighbours, north and east, 2 m away each (room 0.2 m), the flow into the notch
    # between them, the vehicle drifting into it at 0.3 m/s though told to stop. The
    # projections alternate between the two outward bounds; it takes the nearest velocity
    # that meets both, outward from each. Between two neighbours straight across, no velocity
    # meets both outward bounds: it stops.
    def drifting_between(others, drift):
        others = np.array(others, float)
        spheres = agent_spheres(np.zeros(len(others), int), others, np.arange(len(others)), 1.5,
                                keep_out_m=1.0)
        cmd = one([1.0, 1.0, 0.0], [0.0, 0.0, -5.0], spheres, actual=drift,
                  commanded=[0.0, 0.0, 0.0])
        return cmd.vel_ned_m_s[0], others - np.array([0.0, 0.0, -5.0])

    drift = [0.3 / np.sqrt(2), 0.3 / np.sqrt(2), 0.0]
    vel, offsets = drifting_between([[2.0, 0.0, -5.0], [0.0, 2.0, -5.0]], drift)
    for offset in offsets:
        u = offset / np.linalg.norm(offset)
        coming = float(np.dot(drift, u))
        cap = max(0.2 - 0.6 * coming, 0.0) / HORIZON_S
        assert float(vel @ u) == pytest.approx(cap - (coming - cap), abs=1e-9)
    vel, _ = drifting_between([[2.0, 0.0, -5.0], [-2.0, 0.0, -5.0]], [0.3, 0.0, 0.0])
    np.testing.assert_array_equal(vel, [0.0, 0.0, 0.0])


def fly_lagging(params, turn_deg, seconds=30.0):
    """One vehicle through an obstacle in its way: it follows each setpoint with a 0.6 s first-order
    lag and turned by ``turn_deg`` (PX4's heading error), and the law reads its true motion.
    Returns the least distance to the obstacle's true surface."""
    c, s = np.cos(np.radians(turn_deg)), np.sin(np.radians(turn_deg))
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    centre = np.array([6.0, 0.0, 0.0])
    spheres = obstacle_spheres(1, [centre], [1.0], margin_m=0.5)
    pos, vel, blend = np.array([[0.0, 0.3, 0.0]]), np.zeros((1, 3)), initial_blend(1)
    target, setpoint, least, dt = np.array([[12.0, 0.3, 0.0]]), np.zeros((1, 3)), np.inf, 0.01
    for k in range(int(seconds / dt)):
        if k % 5 == 0:
            cmd = compute_command(np.clip(target - pos, -5, 5), pos, np.zeros(1), blend, spheres,
                                  params, 0.05, vel)
            blend, setpoint = cmd.blend, cmd.vel_ned_m_s @ turn.T
        vel = vel + (setpoint - vel) * dt / 0.6
        pos = pos + vel * dt
        least = min(least, float(np.linalg.norm(pos[0] - centre)) - 1.0)
    assert np.linalg.norm(pos[0] - target[0]) < 0.5  # it got past
    return least


def test_a_lagging_turned_vehicle_keeps_more_than_its_position_error_with_the_cap():
    for turn_deg in (-15.0, 15.0):
        capped, paper = fly_lagging(CAPPED, turn_deg), fly_lagging(PAPER, turn_deg)
        assert capped > 0.3 + 0.2  # the position error, and then some
        assert paper < capped - 0.2


def test_position_motion_is_the_slope_over_its_window():
    motion = PositionMotion(window_s=0.3, min_span_s=0.1)
    assert motion.velocity() is None
    for k in range(11):  # 25 Hz for 0.4 s at (1, -2, 0.5) m/s
        t = 10.0 + 0.04 * k
        motion.add(t, np.array([1.0, -2.0, 0.5]) * t)
    motion.add(10.4, np.array([99.0, 99.0, 99.0]))  # a repeat of a time is ignored
    np.testing.assert_allclose(motion.velocity(), [1.0, -2.0, 0.5])
    motion.clear()
    motion.add(1.0, np.zeros(3))
    motion.add(1.05, np.ones(3))
    assert motion.velocity() is None  # spans less than min_span_s


TALL = LawParams(max_speed_m_s=1.0, trigger_distance_m=3.0, blend_rate_per_s=3.0,
                 response_time_s=0.6, position_error_m=0.3, vertical_position_error_m=0.9,
                 period_s=0.05)


def test_the_room_loses_the_error_along_the_direction_to_the_sphere():
    # The same sphere 2 m of surface away, met from the side (room 2 - e_h) and from above
    # (room 2 - e_v): GNSS and barometers err more in height.
    spheres = obstacle_spheres(1, [[0.0, 0.0, 0.0]], [1.0], margin_m=0.5)
    side = one([-5.0, 0.0, 0.0], [3.0, 0.0, 0.0], spheres, TALL, blend=np.ones(1))
    above = one([0.0, 0.0, 5.0], [0.0, 0.0, -3.0], spheres, TALL, blend=np.ones(1))
    assert -side.vel_ned_m_s[0, 0] == pytest.approx((2.0 - 0.3) / HORIZON_S, rel=1e-9)
    assert above.vel_ned_m_s[0, 2] == pytest.approx((2.0 - 0.9) / HORIZON_S, rel=1e-9)
    # At 45 degrees: the ellipsoid's support function, sqrt(e_h^2 / 2 + e_v^2 / 2).
    slant = np.array([3.0, 0.0, -3.0]) / np.sqrt(2.0)
    cmd = one(-5.0 * slant, slant, spheres, TALL, blend=np.ones(1))
    inward = float(-cmd.vel_ned_m_s[0] @ (slant / np.linalg.norm(slant)))
    assert inward == pytest.approx((2.0 - np.sqrt(0.045 + 0.405)) / HORIZON_S, rel=1e-9)
    # Unset, the vertical error is the horizontal one.
    assert approach_reach_m(TALL, moving=False) == pytest.approx(HORIZON_S + 0.9)
    assert approach_reach_m(CAPPED, moving=False) == pytest.approx(HORIZON_S + 0.3)


def drop_onto_a_sphere(params: LawParams) -> float:
    """Fly straight down at a sphere's centre (first-order lag 0.6 s) for 30 s: the least
    distance from its true surface."""
    centre = np.zeros(3)
    # No margin and a tiny trigger distance: nothing but the cap slows it (no rim to turn to).
    spheres = obstacle_spheres(1, [centre], [1.0], margin_m=0.0)
    params = dataclasses.replace(params, trigger_distance_m=1e-3)
    pos, vel, blend, dt = np.array([[0.0, 0.0, -6.0]]), np.zeros((1, 3)), initial_blend(1), 0.05
    least = np.inf
    for _ in range(int(30.0 / dt)):
        flow = np.array([[0.0, 0.0, 3.0]])
        cmd = compute_command(flow, pos, np.zeros(1), blend, spheres, params, dt, vel)
        blend = cmd.blend
        vel = vel + (cmd.vel_ned_m_s - vel) * dt / 0.6
        pos = pos + vel * dt
        least = min(least, float(np.linalg.norm(pos[0] - centre)) - 1.0)
    return least


def test_a_lagging_vehicle_dropping_onto_a_sphere_keeps_its_vertical_error():
    # By its own estimate it stays at least e_v above the true surface, so an estimate that far
    # off in height keeps the truth out; with one (horizontal) error it comes lower.
    tall = drop_onto_a_sphere(TALL)
    assert tall >= 0.9 - 1e-6
    assert 0.3 - 1e-6 <= drop_onto_a_sphere(CAPPED) < 0.9


def test_a_vehicle_between_two_neighbours_that_both_bind_slows_instead_of_stopping():
    # The state of a PX4 SITL crossing-3d run (a2 between a1 and a3, errors 0.75 m / 1.25 m):
    # the full-speed step breaks both neighbours' caps, and alternating projections do not meet
    # both within their passes. It used to stop there for two minutes; now it slows until both
    # hold, still along its flow.
    params = LawParams(max_speed_m_s=1.0, trigger_distance_m=3.0, blend_rate_per_s=3.0,
                       response_time_s=0.6, position_error_m=0.75,
                       vertical_position_error_m=1.25, period_s=0.05)
    own = np.array([4.13, -4.06, -4.43])
    others = np.array([[7.45, -7.72, -4.57], [7.66, 0.35, -6.65]])
    spheres = agent_spheres(np.array([0, 0]), others, np.array([0, 1]), 2.0, keep_out_m=0.7)
    flow = np.array([8.613, 0.711, -2.891])
    cmd = one(flow, own, spheres, params)
    vel = cmd.vel_ned_m_s[0]
    assert vel @ flow > 0.5 * np.linalg.norm(flow)  # moving, along its flow
    for centre in others:
        u = (centre - own) / np.linalg.norm(centre - own)
        e = np.sqrt(0.75 ** 2 * (1.0 - u[2] ** 2) + 1.25 ** 2 * u[2] ** 2)
        room = 0.5 * (np.linalg.norm(centre - own) - 0.7 - 2.0 * e)
        assert vel @ u <= room / HORIZON_S + 1e-9  # and within each cap
