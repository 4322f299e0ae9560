"""swarmlink.geo: WGS-84 tangent planes, PX4's local-frame projection, and the frame map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmlink.geo import (
    GeodeticPoint,
    LocalFrameMap,
    ecef_from_geodetic,
    geodetic_from_ecef,
    geodetic_from_ned,
    geodetic_to_px4_local,
    ned_from_geodetic,
    px4_local_to_geodetic,
)

ZURICH = GeodeticPoint(47.397742, 8.545594, 488.0)


def test_equator_prime_meridian_is_on_the_x_axis_at_the_semi_major_axis():
    np.testing.assert_allclose(ecef_from_geodetic(GeodeticPoint(0.0, 0.0, 0.0)), [6378137.0, 0.0, 0.0])
    np.testing.assert_allclose(ecef_from_geodetic(GeodeticPoint(90.0, 0.0, 0.0)), [0.0, 0.0, 6356752.314245],
                               atol=1e-5)


@pytest.mark.parametrize("point", [ZURICH, GeodeticPoint(-33.9, 151.2, 50.0), GeodeticPoint(0.0, -179.9, -20.0),
                                   GeodeticPoint(89.5, 45.0, 3000.0), GeodeticPoint(-90.0, 0.0, 10.0)])
def test_ecef_round_trip_is_sub_millimetre(point):
    back = geodetic_from_ecef(ecef_from_geodetic(point))
    assert back.lat_deg == pytest.approx(point.lat_deg, abs=1e-9)
    if abs(point.lat_deg) < 90.0:
        assert back.lon_deg == pytest.approx(point.lon_deg, abs=1e-9)
    assert back.alt_m == pytest.approx(point.alt_m, abs=1e-3)


def test_a_thousandth_of_a_degree_of_latitude_is_about_111_m_north():
    north = GeodeticPoint(ZURICH.lat_deg + 0.001, ZURICH.lon_deg, ZURICH.alt_m)
    ned = ned_from_geodetic(north, ZURICH)
    assert ned[0] == pytest.approx(111.2, abs=0.2)
    assert abs(ned[1]) < 1e-6
    assert abs(ned[2]) < 0.01  # curvature drop over 111 m: ~1 mm


def test_longitude_east_shrinks_with_cos_latitude():
    east = GeodeticPoint(ZURICH.lat_deg, ZURICH.lon_deg + 0.001, ZURICH.alt_m)
    ned = ned_from_geodetic(east, ZURICH)
    assert ned[1] == pytest.approx(111.32 * math.cos(math.radians(ZURICH.lat_deg)) * 1.0028, rel=2e-3)
    assert abs(ned[0]) < 0.01


def test_higher_is_negative_down():
    above = GeodeticPoint(ZURICH.lat_deg, ZURICH.lon_deg, ZURICH.alt_m + 20.0)
    np.testing.assert_allclose(ned_from_geodetic(above, ZURICH), [0.0, 0.0, -20.0], atol=1e-6)


@pytest.mark.parametrize("ned", [[0.0, 0.0, 0.0], [100.0, -250.0, -30.0], [-1500.0, 2000.0, 5.0]])
def test_tangent_plane_round_trip(ned):
    back = ned_from_geodetic(geodetic_from_ned(np.array(ned), ZURICH), ZURICH)
    np.testing.assert_allclose(back, ned, atol=1e-6)


@pytest.mark.parametrize("local", [[0.0, 0.0, 0.0], [10.0, 5.0, -2.0], [-800.0, 1200.0, -40.0]])
def test_px4_projection_round_trip(local):
    point = px4_local_to_geodetic(np.array(local), ZURICH)
    np.testing.assert_allclose(geodetic_to_px4_local(point, ZURICH), local, atol=1e-6)


def test_px4_local_down_is_origin_altitude_minus_altitude():
    point = px4_local_to_geodetic(np.array([0.0, 0.0, -12.5]), ZURICH)
    assert point.alt_m == pytest.approx(ZURICH.alt_m + 12.5)


def test_vehicle_origins_map_into_one_mission_frame():
    # a vehicle whose EKF origin is 100 m north and 8 m lower than the mission origin
    vehicle_origin = px4_local_to_geodetic(np.array([100.0, 0.0, 8.0]), ZURICH)
    frame = LocalFrameMap(vehicle_origin, ZURICH)
    np.testing.assert_allclose(frame.to_mission(np.zeros(3)), [100.0 * 0.99934, 0.0, 8.0], atol=0.1)
    # PX4's sphere and WGS-84 disagree on metres by < 0.3 %, so a local step of 10 m north is
    # 10 m +- 3 cm in the mission frame
    step = frame.to_mission(np.array([10.0, 0.0, 0.0])) - frame.to_mission(np.zeros(3))
    assert step[0] == pytest.approx(10.0, rel=3e-3)


@pytest.mark.parametrize("mission", [[0.0, 0.0, 0.0], [35.0, -12.0, -7.0], [900.0, 900.0, -100.0]])
def test_frame_map_round_trip(mission):
    frame = LocalFrameMap(GeodeticPoint(47.398, 8.546, 490.0), ZURICH)
    np.testing.assert_allclose(frame.to_mission(frame.to_local(np.array(mission))), mission, atol=1e-6)


@pytest.mark.parametrize(("lat", "lon", "alt"), [(91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (math.nan, 0.0, 0.0),
                                                 (0.0, 0.0, math.inf)])
def test_invalid_points_are_refused_with_the_values(lat, lon, alt):
    with pytest.raises(ValueError, match="latitude|finite"):
        GeodeticPoint(lat, lon, alt)
