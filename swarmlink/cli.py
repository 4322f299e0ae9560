"""The ``swarmlink`` command line: argument parsing, logging set-up, printing and exit codes.

Owns everything a user sees on the terminal. The only module that prints, reads ``sys.argv`` or
decides exit codes: 0 success (mission valid, converged), 1 runtime failure (did not converge),
2 usage or mission error. Errors are one line on stderr, ``error: ...``, without a traceback
unless ``--debug``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

from .errors import MissionError, SwarmlinkError
from .mission import Mission, load_mission, summarize_mission

__all__ = ["main", "build_parser"]

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2

log = logging.getLogger("swarmlink")


class _ArgumentParser(argparse.ArgumentParser):
    """argparse that says what to do next on a usage error, and exits 2 like argparse."""

    def error(self, message: str) -> Any:  # noqa: D401 - argparse API
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"error: {message}\nRun '{self.prog} --help' for the options.\n")


def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    parser.add_argument("--log-format", choices=("plain", "json"), default="plain",
                        help="log line format on stderr (default: plain)")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``swarmlink`` with every subcommand."""
    parser = _ArgumentParser(
        prog="swarmlink",
        description="Fly a swarm in provably convergent formation (Zhao & Sun's saturated, "
        "obstacle-aware gradient law).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=_ArgumentParser)

    p_validate = sub.add_parser("validate", help="check a mission file and print a preflight summary")
    p_validate.add_argument("mission", metavar="MISSION", help="mission YAML file")
    _add_common(p_validate)

    p_cred = sub.add_parser(
        "credentials", help="make a swarm's credentials: its own CA, and a certificate and key "
        "for every vehicle, the router and the ground monitor")
    p_cred.add_argument("mission", metavar="MISSION", help="mission YAML file (its vehicle ids)")
    p_cred.add_argument("--out", required=True, metavar="DIR",
                        help="the credentials folder to make (see docs/swarm-bus.md, Security)")
    p_cred.add_argument("--valid-days", type=float, default=365.0, metavar="DAYS",
                        help="how long the certificates are valid (default 365)")
    p_cred.add_argument("--host", action="append", default=None, metavar="NAME_OR_IP",
                        help="a name or IP address the swarm's machines are reached at, put in "
                        "every certificate (repeatable; default localhost and 127.0.0.1)")
    p_cred.add_argument("--force", action="store_true",
                        help="replace the credentials already in DIR (every vehicle then needs "
                        "its new files)")
    _add_common(p_cred)

    p_sim = sub.add_parser("sim", help="fly a mission in the offline simulator (no network)")
    p_sim.add_argument("mission", metavar="MISSION", help="mission YAML file")
    p_sim.add_argument("--json", action="store_true",
                       help="print exactly one JSON summary object on stdout, nothing else")
    p_sim.add_argument("--trace", metavar="FILE.csv",
                       help="write t,id,north,east,down,v_north,v_east,v_down,V per vehicle per tick")
    p_sim.add_argument("--plot", metavar="FILE.png",
                       help="write a PNG: top-view trajectories, V(t), speed(t)")
    _add_common(p_sim)
    _add_run_parser(sub)
    _add_agent_parser(sub)
    _add_router_parser(sub)
    return parser


def _origin(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be LAT,LON,ALT in degrees and m AMSL; got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise argparse.ArgumentTypeError(f"must be LAT,LON,ALT with lat in [-90, 90], lon in "
                                         f"[-180, 180]; got {text!r}")
    return lat, lon, alt


def _add_agent_parser(sub: Any) -> None:
    p = sub.add_parser("agent", help="fly one vehicle of a mission (one process per vehicle)",
                       description="Fly one vehicle: connect, arm, take off to its start, join the "
                       "swarm over Zenoh, fly the formation, land. Ctrl-C lands it.")
    p.add_argument("--mission", required=True, metavar="FILE", help="mission YAML file")
    p.add_argument("--vehicle", required=True, action="append", metavar="ID",
                   help="the vehicle id in the mission; repeat it to fly several vehicles from "
                   "this one process (one thread each, for large simulated swarms on one machine; "
                   "with --mavlink and --sysid given once per vehicle, in the same order)")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink",
                   help="vehicle link implementation (default: pymavlink)")
    p.add_argument("--mavlink", action="append", metavar="URL",
                   help="udpin://HOST:PORT or udpout://HOST:PORT (default: the mission's, else "
                   "PX4 SITL instance k: udpin://0.0.0.0:14540+k)")
    p.add_argument("--sysid", action="append", type=int, metavar="N", help="the vehicle's MAVLink system id "
                   "(default: the mission's, else k+1)")
    p.add_argument("--origin", type=_origin, metavar="LAT,LON,ALT",
                   help="origin of the mission frame (overrides the mission's)")
    p.add_argument("-e", "--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("-l", "--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config (TLS, access control)")
    p.add_argument("--credentials", metavar="DIR",
                   help="the swarm's credentials folder (default: the mission's "
                   "security.credentials): every Zenoh link is then mutual TLS as this vehicle, "
                   "with tls/ endpoints (docs/swarm-bus.md, Security)")
    p.add_argument("--insecure", action="store_true",
                   help="join a plain bus even though the mission names credentials (refused "
                   "when it sets security.required)")
    p.add_argument("--flight-log-dir", metavar="DIR", type=Path,
                   help="write each vehicle's flight log (what it believed and commanded, per "
                   "formation tick) to DIR/flight-<id>.csv")
    p.add_argument("--epoch", type=float, default=0.0, metavar="T",
                   help="the flight log's t counts from this time.monotonic() (default 0)")
    p.add_argument("--land", action="store_true",
                   help="connect, land the vehicle if it is airborne, disarm, exit: no formation")
    p.add_argument("--trim-streams", action="store_true",
                   help="pymavlink backend: also turn off the autopilot's streams the agent "
                   "does not read (GLOBAL_POSITION_INT, ATTITUDE_QUATERNION, HIGHRES_IMU, ...) on "
                   "its link, which halves the telemetry it takes in; only where that link is the "
                   "agent's alone (swarmlink run does it for the mock and PX4 SITL), since PX4's "
                   "rates are per link and another program on it would lose them too")
    _add_common(p)


ROUTER_DEFAULT_LISTEN = "tcp/[::]:7447"
"""Zenoh's own default for a router: every interface, port 7447."""


def _add_router_parser(sub: Any) -> None:
    p = sub.add_parser("router", help="run a Zenoh router for a swarm spread over machines",
                       description="Run a standalone Zenoh router: the meeting point of agents on "
                       "other machines (a ground station, or several vehicles). Agents join with "
                       "'swarmlink agent ... --zenoh-connect ENDPOINT'; routers join each other "
                       "with --connect. Runs until Ctrl-C or SIGTERM.")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {ROUTER_DEFAULT_LISTEN})")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to connect to, e.g. tcp/198.18.0.2:7447 (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="a Zenoh JSON5 config applied first (TLS, access control); the flags "
                   "replace its endpoints")
    p.add_argument("--mission", metavar="FILE",
                   help="the mission whose swarm this router serves: with its credentials "
                   "(security.credentials, or --credentials) every link is mutual TLS and only "
                   "a vehicle's own certificate may speak for it")
    p.add_argument("--credentials", metavar="DIR",
                   help="the swarm's credentials folder (needs --mission); default: the "
                   "mission's security.credentials")
    p.add_argument("--status-every", type=float, default=2.0, metavar="S",
                   help="how often to check who is connected and report changes (default 2 s)")
    _add_common(p)


def _int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: a whole number >= ``low``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number >= {low}; got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be a whole number >= {low}; got {value}")
        return value
    return parse


_positive_int = _int_at_least(1)
_nonnegative_int = _int_at_least(0)


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a port number 1..65535; got {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number 1..65535; got {value}")
    return value


def _add_run_parser(sub: Any) -> None:
    p_run = sub.add_parser(
        "run", help="fly a mission with one agent process per vehicle (mock fleet or real)",
        description="Start an embedded Zenoh router, the vehicles (a mock-vehicle process hosting "
        "every vehicle; one real PX4 SITL instance each with --px4-sitl; none with --no-mock) "
        "and one agent per vehicle; watch the swarm until every agent landed and exited. "
        "Exit 0 converged and landed, 1 otherwise, 2 invalid mission or usage.")
    # Optional to argparse only: a MISSION after --mock-param's values is taken from them
    # (_MockParamAction); main() refuses a run without one.
    p_run.add_argument("mission", metavar="MISSION", nargs="?", help="mission YAML file")
    p_run.set_defaults(run_parser=p_run)
    p_run.add_argument("--json", action="store_true",
                       help="print exactly one JSON summary object on stdout, nothing else")
    p_run.add_argument("--trace", metavar="FILE.csv",
                       help="write t,id,north,east,down,v_north,v_east,v_down,V per vehicle "
                       "per monitor sample (10 Hz, the positions the vehicles reported)")
    p_run.add_argument("--plot", metavar="FILE.png",
                       help="write a PNG: top-view trajectories, V(t), speed(t)")
    p_run.add_argument("--backend", choices=("pymavlink", "mavsdk"),
                       help="the agents' MAVLink backend (default: the agent's)")
    kind = p_run.add_mutually_exclusive_group()
    kind.add_argument("--no-mock", action="store_true",
                      help="fly real vehicles (or PX4 SITL you started): each vehicle's "
                      "mavlink/sysid from the mission, else udpin://0.0.0.0:(14540+k) and sysid k+1")
    kind.add_argument("--px4-sitl", metavar="DIR",
                      help="boot one real PX4 SITL SIH quadcopter per vehicle from the PX4 build "
                      "folder DIR (bin/px4 and etc, e.g. PX4-Autopilot/build/px4_sitl_default); "
                      "instance k at vehicle k's start, on PX4's ports, sysid k+1")
    p_run.add_argument("--kinematics", choices=("px4", "ideal"), default="px4",
                       help="how the mock flies a multicopter: px4 (default) follows setpoints "
                       "with PX4's velocity control and reports positions with estimator errors; "
                       "ideal is a perfect single integrator with exact positions, as 'swarmlink "
                       "sim' assumes; a unicycle mission flies px4's quadcopter steered by forward "
                       "speed and yaw rate, as on PX4 SITL, or with ideal the mock's ideal unicycle")
    p_run.add_argument("--seed", type=int, default=0, metavar="N",
                       help="the mock's random seed: its estimator errors (default 0)")
    p_run.add_argument("--mavlink-port-base", type=_port, default=14540, metavar="ONBOARD",
                       help="vehicle k's onboard link sends to ONBOARD+k (default 14540, PX4 SITL)")
    p_run.add_argument("--mock-bind-port-base", type=_port, default=None, metavar="BIND",
                       help="the mock's vehicle k listens on BIND+k (default 14580, PX4 SITL's, "
                            "or right after the onboard ports when the swarm reaches it)")
    p_run.add_argument("--gcs-port", type=_port, metavar="PORT",
                       help="the mock's GCS links send to PORT (QGroundControl: 14550); "
                       "default: no GCS links")
    p_run.add_argument("--mock-param", nargs="+", action=_MockParamAction, default=[],
                       metavar="NAME=VALUE", help="set a parameter on every mock vehicle")
    p_run.add_argument("--px4-param", nargs="+", action=_MockParamAction, default=[],
                       metavar="NAME=VALUE", help="with --px4-sitl: set a PX4 parameter on every "
                       "instance at boot (e.g. MPC_LAND_SPEED=1.2)")
    p_run.add_argument("--truth", metavar="FILE.jsonl",
                       help="the vehicles' ground truth, from the mock or SIH (default: "
                       "truth.jsonl in the run folder)")
    p_run.add_argument("--vehicles-per-process", type=_positive_int, default=1, metavar="K",
                       help="fly K vehicles from each agent process, one thread each (default 1: "
                       "one process per vehicle, as in the field); more lets one machine simulate "
                       "a larger swarm (pymavlink backend only)")
    p_run.add_argument("--agent-restarts", type=_nonnegative_int, default=2, metavar="N",
                       help="start an agent that died (killed, crashed) again over its airborne "
                       "vehicle up to N times (default 2; its neighbours hover meanwhile), then "
                       "land its vehicle and stop the run")
    p_run.add_argument("--zenoh-config", metavar="FILE",
                       help="a Zenoh JSON5 config for the embedded router, every agent and the "
                       "monitor (TLS, access control, link settings); the run's loopback "
                       "endpoints replace the file's")
    secure = p_run.add_mutually_exclusive_group()
    secure.add_argument("--credentials", metavar="DIR",
                        help="the swarm's credentials folder (default: the mission's "
                        "security.credentials, else throw-away ones made in the run folder)")
    secure.add_argument("--insecure", action="store_true",
                        help="fly on a plain bus: no TLS, no access control (refused when the "
                        "mission sets security.required)")
    p_run.add_argument("--run-dir", metavar="DIR",
                       help="folder for the logs and pids.json (default: a new temporary one)")
    _add_common(p_run)


class _MockParamAction(argparse.Action):
    """``--mock-param A=1 B=2`` (nargs "+"), where a last value that is not NAME=VALUE is the
    MISSION (``run --mock-param A=1 mission.yaml``) unless one came before (``main``)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        values = list(values)
        if len(values) > 1 and "=" not in values[-1]:
            # Not namespace.mission: argparse sets an unfilled "?" positional after this.
            namespace.mission_after_mock_params = values.pop()
        setattr(namespace, self.dest, [*getattr(namespace, self.dest), *values])


class _JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        entry = {"t": round(record.created, 3), "level": record.levelname,
                 "logger": record.name, "agent": getattr(record, "agent", None),
                 "msg": record.getMessage()}
        return json.dumps(entry)


class _AgentIdFilter(logging.Filter):
    """Names on every record whose line it is (``agent``): the bus's own (a LoggerAdapter's),
    else the agent thread's (``agent-ID``: several vehicles in one process), else the process's
    (its vehicle, or what it is: run, router, sim...)."""

    def __init__(self, process: str) -> None:
        super().__init__()
        self.process = process

    def filter(self, record: logging.LogRecord) -> bool:
        if getattr(record, "agent", None) is None:
            thread = record.threadName or ""
            record.agent = thread[len("agent-"):] if thread.startswith("agent-") else self.process
        return True


def _log_identity(args: argparse.Namespace) -> str:
    vehicles = getattr(args, "vehicle", None) if args.command == "agent" else None
    if vehicles:
        return vehicles[0] if len(vehicles) == 1 else f"{vehicles[0]}..{vehicles[-1]}"
    return str(args.command)


#: Plain lines: local time to the millisecond, level, whose line, logger, message.
PLAIN_LOG_FORMAT = "%(asctime)s.%(msecs)03d %(levelname)s [%(agent)s] %(name)s: %(message)s"


def _setup_logging(args: argparse.Namespace) -> None:
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.addFilter(_AgentIdFilter(_log_identity(args)))
    if args.log_format == "json":
        handler.setFormatter(_JsonFormatter())
    else:
        handler.setFormatter(logging.Formatter(PLAIN_LOG_FORMAT, datefmt="%Y-%m-%d %H:%M:%S"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    # Our own loggers speak at the chosen level; libraries (matplotlib, zenoh) only warn.
    root.setLevel(logging.WARNING if not args.verbose else logging.INFO)
    for name in ("swarmlink", "mock_vehicle"):
        logging.getLogger(name).setLevel(level)


def _require_extra(module: str, extra: str, flag: str) -> None:
    """Refuse ``flag`` up front when its optional dependency is not installed."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise MissionError(f"{flag} needs {module}, which is not installed here: "
                           f"pip install 'swarmlink[{extra}]' (or pip install {module})")


def _open_output(path: str, what: str, binary: bool = False) -> IO[Any]:
    """Open an output file before any work is done, so a bad path costs nothing."""
    try:
        return open(path, "wb" if binary else "w", newline=None if binary else "")
    except OSError as exc:
        raise MissionError(f"{path}: cannot write the {what}: {exc.strerror}; "
                           "check that the folder exists and is writable") from exc


def _cmd_validate(args: argparse.Namespace) -> int:
    mission = load_mission(args.mission)
    for line in summarize_mission(mission):
        print(line)
    if mission.security.credentials is not None:
        for line in _credential_lines(mission):
            print(line)
    print(f"ok: {args.mission} is a valid mission")
    return EXIT_OK


_EXPIRY_WARNING_DAYS = 14


def _credential_lines(mission: Mission) -> list[str]:
    """What ``validate`` says of the mission's credentials folder (its problems exit 2)."""
    import datetime as dt

    from .security.credentials import (
        MONITOR_IDENTITY,
        ROUTER_IDENTITY,
        CredentialError,
        survey_credentials,
    )

    assert mission.security.credentials is not None
    identities = (*mission.ids, ROUTER_IDENTITY, MONITOR_IDENTITY)
    try:
        layout, missing, expiry = survey_credentials(mission.security.credentials, identities)
    except CredentialError as exc:
        raise CredentialError(f"{mission.source}: security.credentials: {exc}") from exc
    present = [i for i in identities if i not in missing]
    lines = [f"credentials: {layout.root}: CA and {len(present)} of {len(identities)} "
             f"identities checked (signed by the swarm's CA, common names, keys 0600), valid "
             f"until {expiry:%Y-%m-%d %H:%M} UTC"]
    if missing:
        lines.append(f"credentials: not in this folder: {', '.join(missing)} (fine on a "
                     "vehicle's computer, which holds only its own)")
    left = expiry - dt.datetime.now(dt.timezone.utc)
    if left < dt.timedelta(days=_EXPIRY_WARNING_DAYS):
        lines.append(f"warning: credentials expire in {left.total_seconds() / 86400:.1f} days: "
                     "make new ones with 'swarmlink credentials MISSION --out DIR --force' and "
                     "deploy them before then")
    return lines


def _cmd_credentials(args: argparse.Namespace) -> int:
    from .security.credentials import CredentialError, CredentialLayout, make_credentials
    mission = load_mission(args.mission)
    layout = CredentialLayout(Path(args.out))
    if layout.ca_cert.exists() and not args.force:
        raise CredentialError(
            f"{layout.ca_cert}: credentials are already there; a new CA would lock out every "
            "vehicle that holds the old files: pass --force to replace them, or choose another --out")
    if not args.valid_days > 0:
        raise CredentialError(f"--valid-days must be > 0; got {args.valid_days:g}")
    hosts = tuple(args.host) if args.host else ("localhost", "127.0.0.1")
    layout = make_credentials(layout.root, mission.name, mission.ids, valid_days=args.valid_days,
                              hosts=hosts)
    print(f"credentials for {mission.name} ({len(mission.ids)} vehicles) in {layout.root}, "
          f"valid {args.valid_days:g} days:")
    print(f"  {layout.ca_cert}   the swarm's CA certificate: copy it to every machine")
    print(f"  {layout.ca_key}   the CA's private key: keep it here, never on a vehicle")
    for vid in mission.ids[:3]:
        print(f"  {layout.folder(vid)}/   vehicle {vid}'s certificate and key: copy to {vid} only")
    if len(mission.ids) > 3:
        print(f"  ... and {len(mission.ids) - 3} more under {layout.root / 'vehicles'}")
    print(f"  {layout.folder('@router')}/   the router's")
    print(f"  {layout.folder('@monitor')}/   the ground monitor's")
    return EXIT_OK


class _Progress:
    """A one-line live view on a terminal; sparse plain lines otherwise (logs, CI)."""

    def __init__(self, stream: IO[str], enabled: bool) -> None:
        self.stream = stream
        self.enabled = enabled
        self.tty = enabled and stream.isatty()
        self.last_wall = 0.0

    def __call__(self, snapshot: Any) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not self.tty and now - self.last_wall < 2.0:
            return
        self.last_wall = now
        text = (f"sim t={snapshot.time_s:7.1f}/{snapshot.timeout_s:.0f} s  "
                f"V={snapshot.lyapunov:10.4g}  max speed={snapshot.max_speed_m_s:5.2f} m/s")
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _format_float(value: float | None, unit: str) -> str:
    if value is None:
        return "n/a (no obstacles)"
    if math.isinf(value):
        return "inf"
    return f"{value:.3f} {unit}"


def _cmd_sim(args: argparse.Namespace) -> int:
    from .report import write_plot, write_trace
    from .sim import simulate

    mission: Mission = load_mission(args.mission)
    if args.plot:
        _require_extra("matplotlib", "plot", "--plot")
    trace_file = _open_output(args.trace, "trace") if args.trace else None
    if args.plot:
        _open_output(args.plot, "plot", binary=True).close()
    try:
        progress = _Progress(sys.stderr, enabled=not args.json and not args.quiet)
        started = time.monotonic()
        result = simulate(mission, record=bool(args.trace or args.plot), progress=progress)
        wall_s = time.monotonic() - started
        progress.done()
        if trace_file is not None and result.trajectory is not None:
            write_trace(trace_file, result.trajectory)
    finally:
        if trace_file is not None:
            trace_file.close()
    if args.plot and result.trajectory is not None:
        state = "converged" if result.converged else "did not converge"
        write_plot(args.plot, mission, result.trajectory,
                   f"{mission.name}: {mission.control.task}, {len(mission.vehicles)} vehicles, "
                   f"{state} in {result.time_s:.1f} s (simulated)")
    summary = result.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        verdict = "converged" if result.converged else "did NOT converge"
        print(f"{mission.name}: {verdict} at t = {result.time_s:.2f} s "
              f"(V = {result.final_lyapunov:.4g}, tolerance {mission.convergence.tolerance:g}; "
              f"{result.time_s / max(wall_s, 1e-9):.0f}x real time)")
        print(f"  max speed            {_format_float(result.max_speed_m_s, 'm/s')} "
              f"(limit {mission.control.max_speed_m_s:g})")
        print(f"  obstacle clearance   {_format_float(result.min_obstacle_clearance_m, 'm')}")
        print(f"  closest two vehicles {_format_float(result.min_inter_agent_distance_m, 'm')}")
        if args.trace:
            print(f"  trace                {args.trace}")
        if args.plot:
            print(f"  plot                 {args.plot}")
        if not result.converged:
            print(f"  next: raise convergence.timeout_s ({mission.convergence.timeout_s:g} s), "
                  "control.gain or control.max_speed, or check the obstacles and the graph "
                  "(swarmlink validate)")
    return EXIT_OK if result.converged else EXIT_FAILURE


class _RunView:
    """The live view of ``swarmlink run`` on stderr: a block redrawn in place on a terminal,
    a plain block every few seconds otherwise (logs, CI); nothing when disabled."""

    def __init__(self, stream: IO[str], enabled: bool) -> None:
        self.stream = stream
        self.enabled = enabled
        self.tty = enabled and stream.isatty()
        self.drawn = 0
        self.last_wall = -math.inf

    def _lines(self, status: Any) -> list[str]:
        v_text = "-" if status.lyapunov is None else f"{status.lyapunov:.4g}"
        lines = [f"run t={status.elapsed_s:6.1f} s  V={v_text}"]
        for v in status.vehicles:
            pos = ("-" if v.pos_ned_m is None
                   else "[" + ", ".join(f"{x:6.2f}" for x in v.pos_ned_m) + "]")
            speed = "-" if v.speed_m_s is None else f"{v.speed_m_s:4.2f} m/s"
            lines.append(f"  {v.id:<10} {v.phase:<12} {v.mode:<18} {pos}  {speed:>9}  "
                         f"nbrs {v.fresh_neighbours}/{v.neighbours}"
                         + ("  degraded" if v.degraded else "")
                         + (f"  exited {v.exit_code}" if v.exit_code is not None else ""))
        return lines

    def status(self, status: Any) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.last_wall < (0.2 if self.tty else 5.0):
            return
        self.last_wall = now
        lines = self._lines(status)
        if self.tty:
            if self.drawn:
                self.stream.write(f"\x1b[{self.drawn}F")
            self.stream.write("".join(line + "\x1b[K\n" for line in lines))
            self.drawn = len(lines)
        else:
            self.stream.write("\n".join(lines) + "\n")
        self.stream.flush()

    def event(self, text: str) -> None:
        if not self.enabled:
            return
        self.stream.write(f"run: {text}\n")
        self.stream.flush()
        self.drawn = 0  # the block continues below the event line


def _cmd_run(args: argparse.Namespace) -> int:
    from .launcher import RunOptions, RunOptionsError, check_options, run_mission
    from .px4_sitl import Px4BuildError
    from .report import write_plot, write_trace

    mission: Mission = load_mission(args.mission)
    if args.backend == "mavsdk":
        _require_extra("mavsdk", "mavsdk", "--backend mavsdk")
    if args.run_dir:
        try:
            os.makedirs(args.run_dir, exist_ok=True)
        except OSError as exc:
            raise MissionError(f"{args.run_dir}: cannot create the run folder: {exc.strerror}; "
                               "check the path and its permissions") from exc
    if args.zenoh_config is not None:
        from .transport.zenoh_bus import BusConfigError, zenoh_config
        try:
            zenoh_config([], [], args.zenoh_config)
        except BusConfigError as exc:
            raise MissionError(f"--zenoh-config: {exc}") from exc
    if args.truth:
        _open_output(args.truth, "truth file").close()
    if args.plot:
        _require_extra("matplotlib", "plot", "--plot")
    trace_file = _open_output(args.trace, "trace") if args.trace else None
    if args.plot:
        _open_output(args.plot, "plot", binary=True).close()
    # The agents log to files in the run folder, in the format asked for here.
    agent_args = ["--log-format", args.log_format] + (["-v"] if args.verbose else [])
    if not args.verbose:
        # The monitor's neighbour joined/left lines would tear the live view; the agents log them.
        logging.getLogger("swarmlink.transport.zenoh_bus").setLevel(logging.WARNING)
    options = RunOptions(
        mock=not args.no_mock, backend=args.backend,
        onboard_port_base=args.mavlink_port_base, mock_bind_port_base=args.mock_bind_port_base,
        gcs_port=args.gcs_port, mock_params=tuple(args.mock_param),
        px4_params=tuple(args.px4_param), truth_path=args.truth, run_dir=args.run_dir,
        record=bool(args.trace or args.plot), agent_args=tuple(agent_args),
        vehicles_per_process=args.vehicles_per_process, px4_sitl=args.px4_sitl,
        agent_restarts=args.agent_restarts, zenoh_config=args.zenoh_config,
        kinematics=args.kinematics, seed=args.seed, credentials=args.credentials,
        insecure=args.insecure,
    )
    try:
        check_options(mission, options)
    except (RunOptionsError, Px4BuildError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    view = _RunView(sys.stderr, enabled=not args.json and not args.quiet)
    _report_refused_peers()
    try:
        result = run_mission(mission, options, view=view)
        if trace_file is not None and result.trajectory is not None:
            write_trace(trace_file, result.trajectory)
    finally:
        if trace_file is not None:
            trace_file.close()
    summary: dict[str, Any] = result.summary
    if args.plot and result.trajectory is not None and result.trajectory.times_s:
        state = "converged" if summary["converged"] else "did not converge"
        write_plot(args.plot, mission, result.trajectory,
                   f"{mission.name}: {mission.control.task}, {len(mission.vehicles)} vehicles, "
                   f"{state} in {float(summary['time_s']):.1f} s (flown, reported positions)")
    next_step = (f"next: read the logs in {result.run_dir} (agent-ID.log, mock.log or px4-K.out); "
                 "'swarmlink sim' flies the same mission offline")
    if not result.ok:
        from .run_summary import late_ticks_hint

        hint = late_ticks_hint(summary.get("ticks"), len(mission.vehicles),
                               mission.control.rate_hz, may_share_processes=(
                                   options.vehicle_kind == "mock"
                                   and options.vehicles_per_process == 1))
        if hint is not None:
            next_step = f"next: {hint}; the logs are in {result.run_dir}"
    if not result.ok and options.px4_sitl is not None:
        from .px4_sitl import sensors_lost_hint

        hint = sensors_lost_hint(result.run_dir)
        if hint is not None:
            next_step = f"next: {hint}; the logs are in {result.run_dir} (px4-K.out)"
    if args.json:
        print(json.dumps(summary))
        if not result.ok:
            print(f"error: {result.failure}\n{next_step}", file=sys.stderr)
        return EXIT_OK if result.ok else EXIT_FAILURE
    verdict = "converged and landed" if result.ok else f"FAILED: {result.failure}"
    print(f"{mission.name}: {verdict}")
    final_v = summary["final_V"]
    print(f"  converged            {'yes' if summary['converged'] else 'no'} at t = "
          f"{float(summary['time_s']):.2f} s of formation flight (V = "
          f"{'n/a' if final_v is None else format(final_v, '.4g')}, tolerance "
          f"{mission.convergence.tolerance:g})")
    held_s, entries = summary.get("held_time_s"), summary.get("converged_entries") or 0
    if held_s is not None and entries > 1:
        # A ringing swarm: its first convergence is not the one it landed on.
        print(f"  held from            t = {float(held_s):.2f} s (a vehicle converged "
              f"{entries} times: V rang about the tolerance)")
    print(f"  max speed            {_format_float(summary['max_speed'], 'm/s')} "
          f"(limit {mission.control.max_speed_m_s:g})")
    print(f"  obstacle clearance   {_format_float(summary['min_obstacle_clearance'], 'm')}")
    distance = summary["min_inter_agent_distance"]
    print(f"  closest two vehicles {_format_float(distance, 'm') if distance is not None else 'n/a'}")
    truth = summary["truth"]
    if truth is None:
        print("  true clearance, pair n/a: these vehicles give no ground truth (--no-mock)")
    else:
        print(f"  true clearance       {_format_float(truth['min_obstacle_clearance'], 'm')}, "
              f"closest true pair {_format_float(truth['min_inter_agent_distance'], 'm') if truth['min_inter_agent_distance'] is not None else 'n/a'} "
              f"({truth['samples']} true states)")
        errors = {vid: e for vid, e in (truth.get("estimate_error") or {}).items() if e}
        if errors:
            h = max(errors, key=lambda vid: errors[vid]["horizontal_p99"])
            v = max(errors, key=lambda vid: errors[vid]["vertical_p99"])
            print(f"  estimate vs truth    off by up to {errors[h]['horizontal_p99']:.2f} m "
                  f"horizontally ({h}), {errors[v]['vertical_p99']:.2f} m vertically ({v}) "
                  f"(99th percentiles; avoidance.position_error "
                  f"{mission.avoidance.position_error_m:g} m, vertical_position_error "
                  f"{mission.avoidance.vertical_error_m:g} m)")
        if truth.get("estimate_warning"):
            print(f"  WARNING: {truth['estimate_warning']}")
    phases = summary["phases"]
    print("  phases (s from launch, last vehicle) "
          + ", ".join(f"{p} {t:.1f}" for p, t in phases.items()))
    ticks = summary.get("ticks")
    if ticks and ticks["ticks"]:
        in_formation = (f"{100.0 * ticks['formation_late'] / ticks['formation_ticks']:.2f} % in "
                        "formation flight, " if ticks["formation_ticks"] else "")
        most = ticks["most_late"]
        most_text = f"most on {most['vehicle']}, {most['late']} of {most['ticks']}; " if most else ""
        print(f"  late control ticks   {100.0 * ticks['late'] / ticks['ticks']:.2f} % of "
              f"{ticks['ticks']} ({in_formation}{most_text}the slowest that ran ended "
              f"{ticks['worst_ms']:.0f} ms after it was due)")
    dropped = summary["dropped"]
    lost = {k: v for k, v in dropped.items() if v}
    print(f"  dropped messages     {lost if lost else 'none'}")
    security = summary.get("security") or {}
    print("  swarm bus            " + (
        "plain (--insecure): no TLS, no access control" if security.get("bus") == "plain" else
        f"mutual TLS, access control per vehicle ({'throw-away ' if security.get('throwaway') else ''}"
        f"credentials in {security.get('credentials')})"))
    vehicles = summary["vehicles"]
    for vid, info in vehicles.items():
        why = result.agent_failures.get(vid)
        notes = [f"restarted {info['restarts']}x"] if info.get("restarts") else []
        if info.get("forced_disarm"):
            notes.append("landing stalled: force-disarmed")
        if info.get("landed_disarmed") is False:
            notes.append("NOT landed and disarmed by the truth: check the vehicle")
        print(f"  {vid:<20} exit {info['exit_code']}, final phase {info['final_phase']}"
              + "".join(f"; {n}" for n in notes) + (f" ({why})" if why else ""))
    print(f"  run folder           {result.run_dir}")
    if args.trace:
        print(f"  trace                {args.trace}")
    if args.plot:
        print(f"  plot                 {args.plot}")
    if not result.ok:
        print(f"  {next_step}")
    return EXIT_OK if result.ok else EXIT_FAILURE


def _cmd_agent(args: argparse.Namespace) -> int:
    import signal

    from .agent import AgentOptions, run_agent, run_agents
    from .clock import MonotonicClock

    mission = load_mission(args.mission)
    vehicles: list[str] = args.vehicle
    for vid in vehicles:
        if vid not in mission.ids:
            raise MissionError(f"{args.mission}: --vehicle {vid}: no such vehicle; the "
                               f"mission has {', '.join(mission.ids)}")
    if len(set(vehicles)) != len(vehicles):
        raise MissionError(f"--vehicle: each vehicle may be named once; got {', '.join(vehicles)}")
    for flag, values in (("--mavlink", args.mavlink), ("--sysid", args.sysid)):
        if values and len(values) != len(vehicles):
            raise MissionError(f"{flag}: give it once per --vehicle ({len(vehicles)} times) or not "
                               f"at all; got {len(values)}")
    if mission.origin is None and args.origin is None:
        raise MissionError(
            f"{args.mission}: origin: missing; an agent needs the mission frame's origin (lat, "
            "lon, alt of its 0: e.g. the field's take-off point), from the mission or --origin "
            "LAT,LON,ALT (swarmlink run passes PX4 SITL's default home to its own vehicles)")
    if args.backend == "mavsdk":
        _require_extra("mavsdk", "mavsdk", "--backend mavsdk")
    if len(vehicles) > 1 and args.backend == "mavsdk":
        raise MissionError("--backend mavsdk flies one vehicle per process; name one --vehicle, "
                           "or use the pymavlink backend to fly several")
    securities, group_security, listen = _agent_security(args, mission, vehicles)
    from .transport.zenoh_bus import BusConfigError, zenoh_config
    try:  # what each agent's session will be given: a bad file or endpoint is a usage error
        zenoh_config(list(args.zenoh_connect), list(listen), args.zenoh_config,
                     security=securities[0])
    except BusConfigError as exc:
        raise MissionError(str(exc)) from exc  # it names the flag or file
    stop: list[str] = []

    def on_signal(signum: int, frame: object) -> None:
        stop.append(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    options = [AgentOptions(
        vehicle_id=vid, backend=args.backend,
        mavlink_url=args.mavlink[k] if args.mavlink else None,
        sysid=args.sysid[k] if args.sysid else None,
        origin=args.origin, zenoh_connect=tuple(args.zenoh_connect),
        zenoh_listen=tuple(listen), zenoh_config=args.zenoh_config, security=securities[k],
        flight_log_dir=args.flight_log_dir, epoch_s=args.epoch, land_only=args.land,
        trim_streams=args.trim_streams,
    ) for k, vid in enumerate(vehicles)]
    stop_requested = lambda: stop[0] if stop else None  # noqa: E731
    _warn_of_tcp_timers(args.zenoh_connect + args.zenoh_listen)
    _report_refused_peers()
    if len(options) == 1:
        agent = run_agent(mission, options[0], MonotonicClock(), stop_requested=stop_requested)
        print(json.dumps(agent.summary()), flush=True)
        return agent.exit_code
    code = EXIT_OK
    for outcome in run_agents(mission, options, MonotonicClock(), stop_requested=stop_requested,
                              group_security=group_security):
        if isinstance(outcome, Exception):
            print(f"error: {type(outcome).__name__}: {outcome}", file=sys.stderr)
            code = max(code, EXIT_FAILURE)
        else:
            print(json.dumps(outcome.summary()), flush=True)
            code = max(code, outcome.exit_code)
    return code


def _agent_security(args: argparse.Namespace, mission: Mission, vehicles: list[str]) -> tuple[
        list[Any], Any, list[str]]:
    """Each vehicle's bus security, the shared session's (several vehicles), and the listen
    endpoints; checked before anything starts (bad files or endpoints exit 2)."""
    from .transport.zenoh_security import check_secure_endpoints, process_group, resolve_security

    if args.insecure and args.credentials:
        raise MissionError("--insecure and --credentials: choose one")
    if args.insecure and mission.security.required:
        raise MissionError(f"--insecure: {args.mission} sets security.required, so no session "
                           "of this swarm may run without credentials")
    folder = None if args.insecure else args.credentials or mission.security.credentials
    source = "--credentials" if args.credentials else args.mission
    securities = [resolve_security(folder, mission.security.required, vid, mission.name,
                                   mission.ids, source=source) for vid in vehicles]
    listen = list(args.zenoh_listen)
    log = logging.getLogger("swarmlink.agent")
    if securities[0] is None:
        log.warning("the swarm bus is plain (no credentials): anyone who reaches it can speak "
                    "for any vehicle; make credentials with 'swarmlink credentials MISSION --out "
                    "DIR' and pass --credentials DIR")
        return securities, None, listen
    assert folder is not None
    check_secure_endpoints(args.zenoh_connect, "--zenoh-connect", folder)
    check_secure_endpoints(listen, "--zenoh-listen", folder)
    listen = listen or ["tls/[::]:0"]  # Zenoh's own default would be plain tcp/[::]:0
    group = process_group(securities[0], vehicles) if len(vehicles) > 1 else None
    log.info("the swarm bus is mutual TLS as %s (credentials in %s)",
             group.identity if group is not None else vehicles[0], folder)
    return securities, group, listen


def _report_refused_peers() -> None:
    """Zenoh's own refusals (a peer without this swarm's credentials) into our log, once per
    source and reason a minute (``transport/zenoh_log.py``); called once the command's input
    is checked and before its first session opens."""
    from .transport.zenoh_log import install_zenoh_log_bridge

    install_zenoh_log_bridge(window_s=60.0)


def _warn_of_tcp_timers(endpoints: list[str], say: Callable[[str], None] | None = None) -> None:
    """Say once, at start, when this machine's TCP re-send timers would stall a bus that leaves
    it (``transport/tcp_tuning.py``); a bus on loopback only (``swarmlink run``) is not told.
    No endpoints at all means Zenoh's defaults: listening on every interface."""
    from .transport.tcp_tuning import all_loopback, retransmit_advice

    if endpoints and all_loopback(endpoints):
        return
    advice = retransmit_advice()
    if advice is not None:
        (say or logging.getLogger("swarmlink.agent").warning)(advice)


def _cmd_router(args: argparse.Namespace) -> int:
    import signal
    import threading

    from .transport.zenoh_bus import BusConfigError, Router, zenoh_config

    if not (math.isfinite(args.status_every) and args.status_every > 0):
        print(f"error: --status-every must be > 0 s; got {args.status_every}", file=sys.stderr)
        return EXIT_USAGE
    security = None
    if args.credentials and not args.mission:
        raise MissionError("--credentials needs --mission FILE: the router's access control "
                           "names the mission's swarm and vehicles")
    if args.mission:
        from .security.credentials import ROUTER_IDENTITY
        from .transport.zenoh_security import check_secure_endpoints, resolve_security
        mission = load_mission(args.mission)
        folder = args.credentials or mission.security.credentials
        security = resolve_security(folder, mission.security.required, ROUTER_IDENTITY,
                                    mission.name, mission.ids,
                                    source="--credentials" if args.credentials else args.mission)
        if folder is not None:
            check_secure_endpoints(args.listen, "--listen", folder)
            check_secure_endpoints(args.connect, "--connect", folder)
    listen = args.listen or [ROUTER_DEFAULT_LISTEN if security is None
                             else ROUTER_DEFAULT_LISTEN.replace("tcp/", "tls/", 1)]
    try:
        zenoh_config(args.connect, listen, args.zenoh_config, mode="router",
                     flags=("--connect", "--listen"), security=security)  # bad input: exit 2
    except BusConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    stopped = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stopped.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    _report_refused_peers()
    try:
        router = Router(listen, connect=args.connect, config_file=args.zenoh_config,
                        security=security)
    except BusConfigError as exc:
        print(f"error: {exc}; is another router or program on that port? Choose another "
              "--listen", file=sys.stderr)
        return EXIT_FAILURE
    with router:
        print(f"swarmlink router: listening on {', '.join(router.endpoints)}"
              + (f", connecting to {', '.join(args.connect)}" if args.connect else "")
              + ("; mutual TLS, access control of swarm " + security.swarm if security else
                 "; plain TCP: anyone who reaches it can speak for any vehicle (--mission with "
                 "credentials makes it secure)")
              + "; agents join with --zenoh-connect ENDPOINT (this machine's address); "
              "Ctrl-C stops", file=sys.stderr, flush=True)
        _warn_of_tcp_timers(list(listen) + list(args.connect), say=lambda text: print(
            f"swarmlink router: warning: {text}", file=sys.stderr, flush=True))
        last: list[tuple[str, str]] | None = None
        while not stopped.wait(args.status_every):
            now = sorted(router.sessions())
            if now != last:
                kinds = {k: sum(1 for _, w in now if w == k) for k in ("peer", "client", "router")}
                said = ", ".join(f"{n} {k}{'s' if n != 1 else ''}" for k, n in kinds.items() if n)
                print(f"swarmlink router: {len(now)} session{'s' if len(now) != 1 else ''}"
                      + (f" ({said})" if said else ""),
                      file=sys.stderr, flush=True)
                last = now
    print("swarmlink router: stopped", file=sys.stderr, flush=True)
    return EXIT_OK


_COMMANDS = {"validate": _cmd_validate, "credentials": _cmd_credentials, "sim": _cmd_sim, "run": _cmd_run, "agent": _cmd_agent,
             "router": _cmd_router}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``swarmlink``; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(list(argv) if argv is not None else None)
        if args.command == "run":
            after = getattr(args, "mission_after_mock_params", None)
            if args.mission is None:
                args.mission = after
            elif after is not None:  # MISSION came first: it was a parameter after all
                args.mock_param.append(after)
            if args.mission is None:
                args.run_parser.error("the following arguments are required: MISSION")
    except SystemExit as exc:  # usage error (2, message printed) or --help (0)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    _setup_logging(args)
    if args.command not in ("run", "agent", "router"):
        return _run_command(args)
    from .transport.zenoh_bus import abandoned_closes, exit_if_a_close_was_abandoned
    before = abandoned_closes()
    code = _run_command(args)
    # A Zenoh close left running on a cut network would abort Python's shutdown (exit -6).
    exit_if_a_close_was_abandoned(code, since=before)
    return code


def _run_command(args: argparse.Namespace) -> int:
    try:
        return _COMMANDS[args.command](args)
    except MissionError as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except SwarmlinkError as exc:
        if args.debug:
            raise
        print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`swarmlink sim ... | head`): not an error of ours.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK


if __name__ == "__main__":  # pragma: no cover - python -m swarmlink.cli
    sys.exit(main())
