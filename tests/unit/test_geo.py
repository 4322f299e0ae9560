"""swarmlink.geo: WGS-84 tangent planes, PX4's local-frame projection, and the frame map.

The conversions are checked against an independent implementation, pymap3d: its
``geodetic2ned`` / ``ned2geodetic`` / ``geodetic2ecef`` / ``ecef2geodetic`` for the WGS-84
mission frame, and its Vincenty ``vreckon`` / ``vdist`` on PX4's 6 371 km sphere for PX4's
azimuthal equidistant ``MapProjection`` (on a sphere Vincenty's direct and inverse problems are
the great-circle ones, i.e. exactly that projection's definition: range and bearing from the
origin). Round trips stay too, but they cannot catch a projection that is wrong both ways.

Tolerances: geo.py calls both transforms exact, so they are asserted to a micrometre for the
WGS-84 frame (geo.py and pymap3d agree to ~1e-8 m) and to 10 um for PX4's projection (pymap3d's
Vincenty iterations stop at 1e-12 rad = 6 um on the Earth; the agreement is ~1e-9 m except
~1e-6 m near the pole). ``test_*_oracle_catches_*`` show that the same checks fail for
deliberately wrong projections (north/east swapped, a mirrored frame, flat-earth down, the wrong
sphere or plane, an equirectangular approximation).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pymap3d
import pytest
from pymap3d.vincenty import vdist, vreckon

from swarmlink.geo import (
    PX4_EARTH_RADIUS_M,
    WGS84_A_M,
    WGS84_F,
    GeodeticPoint,
    LocalFrameMap,
    Vec3,
    ecef_from_geodetic,
    geodetic_from_ecef,
    geodetic_from_ned,
    geodetic_to_px4_local,
    ned_from_geodetic,
    ned_rotation,
    px4_local_to_geodetic,
)

ZURICH = GeodeticPoint(47.397742, 8.545594, 488.0)

WGS84 = pymap3d.Ellipsoid.from_name("wgs84")
#: PX4 ``lib/geo``'s CONSTANTS_RADIUS_OF_EARTH, written out here rather than taken from geo.py.
PX4_SPHERE = pymap3d.Ellipsoid(6_371_000.0, 6_371_000.0, name="PX4 MapProjection sphere")

WGS84_TOL_M = 1e-6
PX4_TOL_M = 1e-5

ORIGINS = [
    ZURICH,
    GeodeticPoint(0.0, 0.0, 0.0),  # equator, prime meridian
    GeodeticPoint(-33.9, 151.2, 50.0),  # southern and eastern hemispheres
    GeodeticPoint(64.1, -21.9, 30.0),
    GeodeticPoint(78.2, 15.6, 10.0),  # Svalbard
    GeodeticPoint(89.95, -40.0, 2800.0),  # 5.6 km from the North Pole: the 10 and 50 km points cross it
    GeodeticPoint(-85.0, 120.0, 3000.0),
    GeodeticPoint(-16.5, 179.9995, 5.0),  # 53 m west of the antimeridian: points east cross it
    GeodeticPoint(52.0, -179.9999, -20.0),  # 7 m east of it: points west cross it
]
ORIGIN_IDS = [f"{o.lat_deg:+.4f},{o.lon_deg:+.4f}" for o in ORIGINS]

DISTANCES_M = (1.0, 10.0, 100.0, 1_000.0, 10_000.0, 50_000.0)
BEARINGS_DEG = (0.0, 37.0, 90.0, 143.0, 180.0, 251.0, 270.0, 322.0)
DOWNS_M = (-400.0, 0.0, 25.0)


def _offsets() -> list[Vec3]:
    """NED offsets [m] from 1 m to 50 km in eight directions, above, level with and below."""
    return [
        np.array([d * math.cos(math.radians(b)), d * math.sin(math.radians(b)), down])
        for d in DISTANCES_M for b in BEARINGS_DEG for down in DOWNS_M
    ]


OFFSETS = _offsets()


def _point(lat_deg: float, lon_deg: float, alt_m: float) -> GeodeticPoint:
    """A GeodeticPoint from pymap3d's outputs (numpy scalars; longitudes possibly in 0..360)."""
    return GeodeticPoint(float(lat_deg), math.remainder(float(lon_deg), 360.0), float(alt_m))


def _gap_m(a: GeodeticPoint, b: GeodeticPoint) -> float:
    """Straight-line distance [m] between two points, by pymap3d's ECEF (no pole or wrap trouble)."""
    pa = np.array(pymap3d.geodetic2ecef(a.lat_deg, a.lon_deg, a.alt_m, ell=WGS84), dtype=np.float64)
    pb = np.array(pymap3d.geodetic2ecef(b.lat_deg, b.lon_deg, b.alt_m, ell=WGS84), dtype=np.float64)
    return float(np.linalg.norm(pa - pb))


# -- the oracles: pymap3d only -----------------------------------------------------------------


def _oracle_geodetic_from_ned(ned: Vec3, origin: GeodeticPoint) -> GeodeticPoint:
    return _point(*pymap3d.ned2geodetic(*ned, origin.lat_deg, origin.lon_deg, origin.alt_m, ell=WGS84))


def _oracle_ned_from_geodetic(point: GeodeticPoint, origin: GeodeticPoint) -> Vec3:
    return np.array(pymap3d.geodetic2ned(point.lat_deg, point.lon_deg, point.alt_m,
                                         origin.lat_deg, origin.lon_deg, origin.alt_m, ell=WGS84),
                    dtype=np.float64)


def _oracle_px4_local_to_geodetic(local: Vec3, origin: GeodeticPoint) -> GeodeticPoint:
    """PX4's reproject: go ``hypot(n, e)`` along the great circle at bearing ``atan2(e, n)``."""
    north, east, down = (float(v) for v in local)
    alt_m = origin.alt_m - down
    if north == 0.0 and east == 0.0:
        return GeodeticPoint(origin.lat_deg, origin.lon_deg, alt_m)
    lat, lon = vreckon(origin.lat_deg, origin.lon_deg, math.hypot(north, east),
                       math.degrees(math.atan2(east, north)), ell=PX4_SPHERE)
    return _point(lat, lon, alt_m)


def _oracle_geodetic_to_px4_local(point: GeodeticPoint, origin: GeodeticPoint) -> Vec3:
    """PX4's project: great-circle range and bearing from the origin, as north/east."""
    range_m, bearing_deg = (float(v) for v in vdist(origin.lat_deg, origin.lon_deg,
                                                    point.lat_deg, point.lon_deg, ell=PX4_SPHERE))
    bearing = math.radians(bearing_deg)
    return np.array([range_m * math.cos(bearing), range_m * math.sin(bearing), origin.alt_m - point.alt_m])


# -- worst disagreement of an implementation with an oracle over the spread ----------------------

NedFrom = Callable[[GeodeticPoint, GeodeticPoint], Vec3]
GeodeticFrom = Callable[[Vec3, GeodeticPoint], GeodeticPoint]


def _worst_ned_error(ned_from: NedFrom, origin: GeodeticPoint, point_from: GeodeticFrom,
                     oracle: NedFrom, max_distance_m: float = math.inf) -> tuple[float, str]:
    """Largest |ned_from(p, origin) - oracle(p, origin)| [m] over the points ``point_from`` puts
    at ``OFFSETS`` (up to ``max_distance_m`` away) about ``origin``, and which offset it was."""
    worst = (0.0, "")
    for offset in OFFSETS:
        if math.hypot(offset[0], offset[1]) > max_distance_m:
            continue
        point = point_from(offset, origin)
        error = float(np.max(np.abs(ned_from(point, origin) - oracle(point, origin))))
        worst = max(worst, (error, f"offset {offset.round(3).tolist()} -> {point}"))
    return worst


def _worst_point_error(geodetic_from: GeodeticFrom, origin: GeodeticPoint,
                       oracle: GeodeticFrom) -> tuple[float, str]:
    """Largest distance [m] between ``geodetic_from(offset, origin)`` and the oracle's point."""
    worst = (0.0, "")
    for offset in OFFSETS:
        error = _gap_m(geodetic_from(offset, origin), oracle(offset, origin))
        worst = max(worst, (error, f"offset {offset.round(3).tolist()}"))
    return worst


def _mission_ned_error(ned_from: NedFrom, origin: GeodeticPoint,
                       max_distance_m: float = math.inf) -> tuple[float, str]:
    return _worst_ned_error(ned_from, origin, _oracle_geodetic_from_ned, _oracle_ned_from_geodetic, max_distance_m)


def _px4_local_error(local_from: NedFrom, origin: GeodeticPoint,
                     max_distance_m: float = math.inf) -> tuple[float, str]:
    return _worst_ned_error(local_from, origin, _oracle_px4_local_to_geodetic, _oracle_geodetic_to_px4_local,
                            max_distance_m)


# -- constants --------------------------------------------------------------------------------


def test_the_ellipsoid_and_the_sphere_are_wgs84_and_px4s():
    assert WGS84_A_M == WGS84.semimajor_axis
    assert WGS84_F == pytest.approx(WGS84.flattening, rel=1e-12)
    assert PX4_EARTH_RADIUS_M == PX4_SPHERE.semimajor_axis


# -- ECEF -------------------------------------------------------------------------------------


def test_equator_prime_meridian_is_on_the_x_axis_at_the_semi_major_axis():
    np.testing.assert_allclose(ecef_from_geodetic(GeodeticPoint(0.0, 0.0, 0.0)), [6378137.0, 0.0, 0.0])
    np.testing.assert_allclose(ecef_from_geodetic(GeodeticPoint(90.0, 0.0, 0.0)), [0.0, 0.0, 6356752.314245],
                               atol=1e-5)


ECEF_POINTS = [GeodeticPoint(lat, lon, alt)
               for lat in (-89.99, -85.0, -60.0, -33.9, 0.0, 12.0, 47.4, 78.2, 89.0, 89.5, 89.99)
               for lon in (-180.0, -179.999, -90.0, 0.0, 8.5, 179.999)
               for alt in (-500.0, 0.0, 488.0, 10_000.0)]


def test_ecef_matches_pymap3d_to_a_micrometre():
    for point in ECEF_POINTS:
        expected = pymap3d.geodetic2ecef(point.lat_deg, point.lon_deg, point.alt_m, ell=WGS84)
        np.testing.assert_allclose(ecef_from_geodetic(point), np.array(expected, dtype=np.float64),
                                   rtol=0.0, atol=WGS84_TOL_M, err_msg=str(point))


def test_geodetic_from_ecef_matches_pymap3d_to_a_micrometre():
    # Altitudes up to 10 km: at 100 km pymap3d's non-iterative (You 2000) inverse is itself off by ~1 um.
    for point in ECEF_POINTS:
        ecef = np.array(pymap3d.geodetic2ecef(point.lat_deg, point.lon_deg, point.alt_m, ell=WGS84),
                        dtype=np.float64)
        expected = _point(*pymap3d.ecef2geodetic(*ecef, ell=WGS84))
        got = geodetic_from_ecef(ecef)
        assert got.alt_m == pytest.approx(expected.alt_m, abs=WGS84_TOL_M), point
        assert _gap_m(got, expected) < WGS84_TOL_M, (point, got, expected)


@pytest.mark.parametrize("point", [ZURICH, GeodeticPoint(-33.9, 151.2, 50.0), GeodeticPoint(0.0, -179.9, -20.0),
                                   GeodeticPoint(89.5, 45.0, 3000.0), GeodeticPoint(-90.0, 0.0, 10.0)])
def test_ecef_round_trip_is_sub_millimetre(point):
    back = geodetic_from_ecef(ecef_from_geodetic(point))
    assert back.lat_deg == pytest.approx(point.lat_deg, abs=1e-9)
    if abs(point.lat_deg) < 90.0:
        assert back.lon_deg == pytest.approx(point.lon_deg, abs=1e-9)
    assert back.alt_m == pytest.approx(point.alt_m, abs=1e-3)


# -- the mission frame (WGS-84 tangent plane) against pymap3d -----------------------------------


#: Each of geo.py's four transforms beside its pymap3d oracle: (name, worst error over the spread
#: about an origin, tolerance, the oracle). The mission frame (WGS-84 tangent plane) both ways,
#: then PX4's local frame (azimuthal equidistant on a sphere) against Vincenty on that sphere.
TRANSFORMS = [
    ("ned_from_geodetic", lambda o: _mission_ned_error(ned_from_geodetic, o), WGS84_TOL_M,
     "pymap3d.geodetic2ned"),
    ("geodetic_from_ned", lambda o: _worst_point_error(geodetic_from_ned, o, _oracle_geodetic_from_ned),
     WGS84_TOL_M, "pymap3d.ned2geodetic"),
    ("geodetic_to_px4_local", lambda o: _px4_local_error(geodetic_to_px4_local, o), PX4_TOL_M,
     "pymap3d vdist on PX4's sphere"),
    ("px4_local_to_geodetic",
     lambda o: _worst_point_error(px4_local_to_geodetic, o, _oracle_px4_local_to_geodetic),
     PX4_TOL_M, "pymap3d vreckon on PX4's sphere"),
]


@pytest.mark.parametrize("transform", TRANSFORMS, ids=[t[0] for t in TRANSFORMS])
@pytest.mark.parametrize("origin", ORIGINS, ids=ORIGIN_IDS)
def test_each_transform_matches_its_pymap3d_oracle_from_1_m_to_50_km(transform, origin):
    _, worst_error, tolerance, oracle = transform
    error, where = worst_error(origin)
    assert error < tolerance, f"{error:.3g} m off {oracle} at {where}"


def _ned_swapped(point: GeodeticPoint, origin: GeodeticPoint) -> Vec3:
    return ned_from_geodetic(point, origin)[[1, 0, 2]]


def _ned_mirrored(point: GeodeticPoint, origin: GeodeticPoint) -> Vec3:
    return ned_from_geodetic(point, origin) * np.array([1.0, -1.0, 1.0])


def _ned_flat_down(point: GeodeticPoint, origin: GeodeticPoint) -> Vec3:
    """Horizontal right, but down = altitude difference: ignores the curvature drop (8 cm at 1 km)."""
    ned = ned_from_geodetic(point, origin)
    return np.array([ned[0], ned[1], origin.alt_m - point.alt_m])


def _ned_rotated_at_the_point(point: GeodeticPoint, origin: GeodeticPoint) -> Vec3:
    """Rotates the ECEF difference into NED at the point instead of at the origin."""
    return ned_rotation(point) @ (ecef_from_geodetic(point) - ecef_from_geodetic(origin))


@pytest.mark.parametrize("wrong", [_ned_swapped, _ned_mirrored, _ned_flat_down, _ned_rotated_at_the_point,
                                   geodetic_to_px4_local], ids=lambda f: f.__name__)
@pytest.mark.parametrize("origin", [ZURICH, ORIGINS[4], ORIGINS[7]], ids=lambda o: f"{o.lat_deg:+.4f}")
def test_the_mission_frame_oracle_catches_a_wrong_projection(wrong, origin):
    # within a kilometre already: the flat-earth down is 8 cm off there, the others more
    error, _ = _mission_ned_error(wrong, origin, max_distance_m=1_000.0)
    assert error > 1_000 * WGS84_TOL_M


def test_a_projection_wrong_both_ways_passes_the_round_trip_but_not_the_oracle():
    # north/east swapped in both directions: every round trip closes, the frame is still wrong
    def swapped_inverse(ned: Vec3, origin: GeodeticPoint) -> GeodeticPoint:
        return geodetic_from_ned(np.asarray(ned)[[1, 0, 2]], origin)

    for offset in OFFSETS[:24]:
        np.testing.assert_allclose(_ned_swapped(swapped_inverse(offset, ZURICH), ZURICH), offset, atol=1e-6)
    assert _mission_ned_error(_ned_swapped, ZURICH)[0] > 1.0
    assert _worst_point_error(swapped_inverse, ZURICH, _oracle_geodetic_from_ned)[0] > 1.0


def test_higher_is_negative_down():
    above = GeodeticPoint(ZURICH.lat_deg, ZURICH.lon_deg, ZURICH.alt_m + 20.0)
    np.testing.assert_allclose(ned_from_geodetic(above, ZURICH), [0.0, 0.0, -20.0], atol=1e-6)


@pytest.mark.parametrize("ned", [[0.0, 0.0, 0.0], [100.0, -250.0, -30.0], [-1500.0, 2000.0, 5.0]])
def test_tangent_plane_round_trip(ned):
    back = ned_from_geodetic(geodetic_from_ned(np.array(ned), ZURICH), ZURICH)
    np.testing.assert_allclose(back, ned, atol=1e-6)


# -- PX4's local frame (azimuthal equidistant on a sphere) against pymap3d's Vincenty -------------


def _px4_swapped(point: GeodeticPoint, origin: GeodeticPoint) -> Vec3:
    return geodetic_to_px4_local(point, origin)[[1, 0, 2]]


def _px4_equirectangular(point: GeodeticPoint, origin: GeodeticPoint) -> Vec3:
    """The small-angle shortcut: north = R dlat, east = R dlon cos(lat0)."""
    d_lon = math.remainder(point.lon_deg - origin.lon_deg, 360.0)
    return np.array([
        PX4_EARTH_RADIUS_M * math.radians(point.lat_deg - origin.lat_deg),
        PX4_EARTH_RADIUS_M * math.radians(d_lon) * math.cos(math.radians(origin.lat_deg)),
        origin.alt_m - point.alt_m,
    ])


def _px4_on_the_wgs84_equator_radius(point: GeodeticPoint, origin: GeodeticPoint) -> Vec3:
    return geodetic_to_px4_local(point, origin) * np.array([WGS84_A_M / PX4_EARTH_RADIUS_M] * 2 + [1.0])


@pytest.mark.parametrize("wrong", [_px4_swapped, _px4_equirectangular, _px4_on_the_wgs84_equator_radius,
                                   ned_from_geodetic], ids=lambda f: f.__name__)
@pytest.mark.parametrize("origin", [ZURICH, ORIGINS[1], ORIGINS[8]], ids=lambda o: f"{o.lat_deg:+.4f}")
def test_the_px4_oracle_catches_a_wrong_projection(wrong, origin):
    # within 10 km: the equirectangular shortcut is worst off the equator (at it, 3 mm at 10 km)
    error, _ = _px4_local_error(wrong, origin, max_distance_m=10_000.0)
    assert error > 100 * PX4_TOL_M


@pytest.mark.parametrize("local", [[0.0, 0.0, 0.0], [10.0, 5.0, -2.0], [-800.0, 1200.0, -40.0]])
def test_px4_projection_round_trip(local):
    point = px4_local_to_geodetic(np.array(local), ZURICH)
    np.testing.assert_allclose(geodetic_to_px4_local(point, ZURICH), local, atol=1e-6)


def test_px4_local_down_is_origin_altitude_minus_altitude():
    point = px4_local_to_geodetic(np.array([0.0, 0.0, -12.5]), ZURICH)
    assert point.alt_m == pytest.approx(ZURICH.alt_m + 12.5)


# -- the frame map: PX4 local -> sphere -> WGS-84 mission NED -----------------------------------

# (vehicle EKF origin as a PX4-local offset from the mission origin, mission origin)
FRAME_CASES = [
    ([100.0, 0.0, 8.0], ZURICH),  # 100 m north and 8 m lower
    ([-3_000.0, 4_500.0, -60.0], ZURICH),
    ([250.0, -700.0, 0.0], ORIGINS[4]),  # Svalbard
    ([40.0, 900.0, 12.0], ORIGINS[7]),  # the vehicle origin is across the antimeridian
]
LOCALS = [np.array(v) for v in ([0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, -10.0, -3.0], [35.0, -12.0, -7.0],
                                [-900.0, 900.0, -100.0], [6_000.0, 2_500.0, -300.0])]


@pytest.mark.parametrize(("vehicle_offset", "mission_origin"), FRAME_CASES)
def test_frame_map_matches_pymap3d_both_ways(vehicle_offset, mission_origin):
    vehicle_origin = _oracle_px4_local_to_geodetic(np.array(vehicle_offset), mission_origin)
    frame = LocalFrameMap(vehicle_origin, mission_origin)
    for local in LOCALS:
        expected = _oracle_ned_from_geodetic(_oracle_px4_local_to_geodetic(local, vehicle_origin), mission_origin)
        np.testing.assert_allclose(frame.to_mission(local), expected, rtol=0.0, atol=PX4_TOL_M,
                                   err_msg=f"to_mission({local})")
        mission = local  # the same numbers read as mission-frame NED
        expected = _oracle_geodetic_to_px4_local(_oracle_geodetic_from_ned(mission, mission_origin), vehicle_origin)
        np.testing.assert_allclose(frame.to_local(mission), expected, rtol=0.0, atol=PX4_TOL_M,
                                   err_msg=f"to_local({mission})")


def test_frame_map_oracle_catches_a_map_that_skips_the_sphere():
    # Reading PX4 local as if it were a WGS-84 tangent plane at the vehicle origin is off by the
    # sphere's metre against the meridian radius plus altitude (7e-5 at Zurich, 480 m: 0.7 mm on
    # 10 m) and must fail the same check.
    vehicle_origin = _oracle_px4_local_to_geodetic(np.array([100.0, 0.0, 8.0]), ZURICH)
    local = np.array([10.0, 0.0, 0.0])
    wrong = ned_from_geodetic(geodetic_from_ned(local, vehicle_origin), ZURICH)
    expected = _oracle_ned_from_geodetic(_oracle_px4_local_to_geodetic(local, vehicle_origin), ZURICH)
    assert np.max(np.abs(wrong - expected)) > PX4_TOL_M


@pytest.mark.parametrize("mission", [[0.0, 0.0, 0.0], [35.0, -12.0, -7.0], [900.0, 900.0, -100.0]])
def test_frame_map_round_trip(mission):
    frame = LocalFrameMap(GeodeticPoint(47.398, 8.546, 490.0), ZURICH)
    np.testing.assert_allclose(frame.to_mission(frame.to_local(np.array(mission))), mission, atol=1e-6)


@pytest.mark.parametrize(("lat", "lon", "alt"), [(91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (math.nan, 0.0, 0.0),
                                                 (0.0, 0.0, math.inf)])
def test_invalid_points_are_refused_with_the_values(lat, lon, alt):
    with pytest.raises(ValueError, match="latitude|finite"):
        GeodeticPoint(lat, lon, alt)
