"""The preflight summary: what ``swarmlink validate`` prints about a validated ``Mission``.

This module owns the wording of ``summarize_mission``, a line per concern (name, vehicles, task
and kinematics, graph, frame, origin, limits, obstacles, avoidance and its approach cap,
convergence, what happens once converged, network staleness, the offboard-loss failsafe,
security, MAVLink endpoints, the sampled and the lagged loop, then every warning), and its
``_*_line`` helpers.

It reads a ``Mission`` that is valid already and must not check or warn: a problem is found by
``swarmlink.mission_schema`` or ``swarmlink.mission_checks`` and reaches the summary as one of
``Mission.warnings``. The thresholds and margins it quotes come from ``mission_checks``, so the
summary and the warnings cannot disagree. It returns lines: it must not print (``cli.py``
does), log, read files, fly, open sockets or look at clocks. Only ``swarmlink.mission`` imports
it.
"""

from __future__ import annotations

from swarmlink.control.rigidity import hessian_max_eigenvalue
from swarmlink.checks import show_vec
from swarmlink.mission_checks import (
    LAGGED_LOOP_RINGS,
    governing_error_m,
    lagged_damping_ratio,
    needed_margin_m,
)
from swarmlink.mission_schema import _abbreviate, _named_edge_count, _named_edges
from swarmlink.mission_types import GRAPH_KINDS, Mission, SecurityConfig

__all__ = ["summarize_mission"]

_FAILSAFE_WORDS = {"hold": "hold", "land": "land", "rtl": "rtl (return to launch)"}


def _lagged_line(m: Mission, lam: float) -> str:
    """What the vehicles' lag does to the flow's stiffest mode, in the preflight summary."""
    a, c = m.avoidance, m.control
    if a.response_time_s <= 0:
        return "lagged loop: none (response_time 0)"
    lagged = c.gain * lam * (a.response_time_s + 1.0 / c.rate_hz)
    verdict = "rings" if lagged >= LAGGED_LOOP_RINGS else "settles"
    return (f"lagged loop: gain*lambda_max*(response_time + 1/rate_hz) = {lagged:.3g} "
            f"({verdict}; damping ratio {lagged_damping_ratio(lagged):.2f}; rings from "
            f"{LAGGED_LOOP_RINGS:g})")


def _approach_line(m: Mission) -> str:
    """What the approach cap means for this mission, in the preflight summary."""
    a, c = m.avoidance, m.control
    if a.response_time_s <= 0:
        return ("approach: no cap (response_time 0: vehicles taken to follow setpoints at once; "
                "real multicopters lag about 0.6 s)")
    horizon_s = 4.0 * (a.response_time_s + 1.0 / c.rate_hz)
    level = m.spheres_met_level()
    error = governing_error_m(a, level=level)
    slow_m = horizon_s * c.max_speed_m_s + error
    errors = (f"{a.position_error_m:g} m" if a.vertical_error_m == a.position_error_m else
              f"{a.position_error_m:g} m horizontally, {a.vertical_error_m:g} m vertically")
    return (f"approach: speed toward an obstacle <= (room - {errors}) / "
            f"{horizon_s:.3g} s (response time {a.response_time_s:g} s): slows from "
            f"{slow_m:.3g} m of its surface at max_speed; margin {a.margin_m:g} m, needs "
            f"{needed_margin_m(c, a, level=level):.3g} m (position error + one control step)")


def _security_line(sec: SecurityConfig) -> str:
    """What the bus's security means for this mission (the files are checked by the CLI)."""
    if sec.credentials is None:
        return ("security: no credentials named: 'swarmlink run' makes throw-away ones for its "
                "run; an agent " + ("refuses to fly without --credentials" if sec.required
                                    else "without --credentials joins a plain, open bus"))
    return (f"security: mutual TLS with the credentials in {sec.credentials}"
            + ("; required" if sec.required else "; not required (agents without them join "
               "a plain bus)"))


def summarize_mission(m: Mission) -> list[str]:
    """The lines of a short preflight summary, as ``swarmlink validate`` prints them.

    Args:
        m: a validated mission.

    Returns:
        Lines without newlines: name, vehicles, task and kinematics, graph, frame, origin,
        limits, obstacles, avoidance, convergence, what happens once converged, network
        staleness, the offboard-loss failsafe, MAVLink endpoints, the sampled-loop number, then
        every warning prefixed ``warning:``.
    """
    c, a, v = m.control, m.avoidance, m.convergence
    n = len(m.vehicles)
    edges = set(m.edges)
    kind = next((k for k in GRAPH_KINDS
                 if len(edges) == _named_edge_count(k, n) and edges == _named_edges(k, n)),
                "explicit list")
    pos = m.targets_ned_m()
    where = "starts" if c.task == "consensus" else "targets"
    if m.planar:
        frame = f"frame: planar (all {where} at down {pos[0, 2]:.10g} m)"
    else:
        frame = f"frame: 3-D ({where} span down {pos[:, 2].min():.10g} .. {pos[:, 2].max():.10g} m)"
    if m.origin is None:
        origin = ("origin: none: swarmlink run puts the frame's 0 at PX4 SITL's default home "
                  "for its mock and PX4 SITL vehicles; real vehicles (--no-mock, swarmlink "
                  "agent) refuse to fly without origin or --origin")
    else:
        o = m.origin
        origin = f"origin: lat {o.lat_deg:.10g} deg, lon {o.lon_deg:.10g} deg, alt {o.alt_m:.10g} m"
    limits = (f"limits: max speed {c.max_speed_m_s:g} m/s, gain {c.gain:g}, "
              f"control rate {c.rate_hz:g} Hz")
    if c.kinematics == "unicycle":
        limits += f", max yaw rate {c.max_yaw_rate_rad_s:g} rad/s"
    if not m.obstacles:
        obstacles = "obstacles: none"
    else:
        shown = "; ".join(f"radius {o.radius_m:g} m at {show_vec(o.center_ned_m)}"
                          for o in m.obstacles[:3])
        more = f"; ... ({len(m.obstacles) - 3} more)" if len(m.obstacles) > 3 else ""
        obstacles = f"obstacles: {len(m.obstacles)} ({shown}{more})"
    then = "land" if m.on_converged == "land" else "hold until stopped"
    stale = m.network.stale_after_s
    linked = [x for x in m.vehicles if x.mavlink_url is not None or x.sysid is not None]
    if not linked:
        mavlink = "mavlink: no vehicle sets mavlink or sysid (the launcher's defaults)"
    else:
        shown = "; ".join(f"{x.id} {x.mavlink_url or 'default endpoint'}"
                          + ("" if x.sysid is None else f" sysid {x.sysid}") for x in linked[:3])
        more = f"; ... ({len(linked) - 3} more)" if len(linked) > 3 else ""
        mavlink = f"mavlink: {len(linked)} of {n} vehicles set ({shown}{more})"
    lam = hessian_max_eigenvalue(c.task, pos, m.edge_array(), m.planar)
    loop = c.gain * lam / c.rate_hz
    verdict = "diverges" if loop >= 2 else "overshoots" if loop >= 1 else "stable"
    return [
        f"mission: {m.name} (schema {m.schema_version}, {m.source})",
        f"vehicles: {n} ({_abbreviate(m.ids)})",
        f"task: {c.task}; kinematics: {c.kinematics}",
        f"graph: {kind}, {len(m.edges)} edges",
        frame,
        origin,
        limits,
        obstacles,
        f"avoidance: trigger distance {a.trigger_distance_m:g} m, blend rate "
        f"{a.blend_rate_per_s:g} /s, margin {a.margin_m:g} m, agent radius {a.agent_radius_m:g} m",
        _approach_line(m),
        f"convergence: V < {v.tolerance:.4g} (a formation error of "
        f"{m.formation_error_m(v.tolerance):.3g} m"
        + (f", convergence.tolerance_m {v.tolerance_m:g}" if v.tolerance_m is not None else "")
        + f") within {v.timeout_s:g} s",
        f"on converged: hold the formation {v.hold_s:g} s, then {then}",
        f"network: a neighbour is stale after {stale:g} s "
        f"({stale * c.rate_hz:.3g} control periods)",
        f"failsafe: on offboard loss PX4 does {_FAILSAFE_WORDS[m.failsafe.offboard_loss]} "
        "(COM_OBL_RC_ACT)",
        _security_line(m.security),
        mavlink,
        f"sampled loop: gain*lambda_max/rate_hz = {loop:.3g} ({verdict}; lambda_max "
        f"{lam:.4g}; oscillates from 1, diverges from 2)",
        _lagged_line(m, lam),
        *(f"warning: {w}" for w in m.warnings),
    ]
