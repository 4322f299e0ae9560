"""Command line of the mock vehicle: ``mock-vehicle`` / ``python -m mock_vehicle``.

Parsing and validation live here (exit code 2 with a message naming the flag on bad input);
``run(config)`` serves until SIGINT/SIGTERM and returns 0, or 1 when a socket cannot be bound.
This is the only module of the package that touches ``sys.argv``, signals or stderr.
"""

from __future__ import annotations

import argparse
import logging
import math
import re
import signal
import sys
from types import FrameType

from mock_vehicle.geo import GeoOrigin
from mock_vehicle.model import Kinematics
from mock_vehicle.params import parse_param_assignment
from mock_vehicle.server import DEFAULT_HOME, MockServer, ServerConfig

__all__ = ["build_parser", "config_from_args", "main", "run"]

log = logging.getLogger("mock_vehicle")


class UsageError(ValueError):
    """A command-line value is invalid (exit code 2)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mock-vehicle",
        description="PX4 multicopter stand-in on MAVLink 2 (UDP, like PX4 SITL instance k).",
    )
    p.add_argument("--count", type=int, default=1, metavar="N", help="vehicles in this process (default 1)")
    p.add_argument("--sysid", type=int, default=1, metavar="FIRST", help="system id of vehicle 0; vehicle k is FIRST+k (default 1)")
    p.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                   help="home: degrees, degrees, metres AMSL (default PX4 SITL's 47.397742,8.545594,488)")
    p.add_argument("--spawn", nargs="+", default=None, metavar="N,E",
                   help="start of each vehicle, north,east metres from home, one pair per vehicle (default: a row 5 m apart eastwards)")
    p.add_argument("--onboard-port", type=int, default=14540, metavar="PORT",
                   help="vehicle k sends its onboard/API link to 127.0.0.1:PORT+k (default 14540)")
    p.add_argument("--bind-port", type=int, default=14580, metavar="PORT",
                   help="vehicle k's onboard link listens on 127.0.0.1:PORT+k (default 14580)")
    gcs = p.add_mutually_exclusive_group()
    gcs.add_argument("--gcs-port", type=int, default=14550, metavar="PORT", help="GCS links send to 127.0.0.1:PORT (default 14550)")
    gcs.add_argument("--no-gcs", action="store_true", help="no GCS links")
    p.add_argument("--gcs-bind-port", type=int, default=18570, metavar="PORT",
                   help="vehicle k's GCS link listens on 127.0.0.1:PORT+k (default 18570)")
    p.add_argument("--kinematics", choices=[k.value for k in Kinematics], default=Kinematics.PX4.value,
                   help="px4 (default): PX4's velocity controller on SIH's dynamics, telemetry with estimator "
                        "errors; ideal (= single_integrator): exact tracking within the limits, telemetry is the "
                        "truth; unicycle: ideal, horizontal motion only along the heading")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="seed of the px4 estimator errors; vehicle k's come from (N, its sysid) alone (default 0)")
    p.add_argument("--param", action="extend", nargs="+", default=[], metavar="NAME=VALUE",
                   help="set a parameter on every vehicle (repeatable)")
    p.add_argument("--truth", default=None, metavar="FILE.jsonl", help="write every vehicle's true state at 10 Hz")
    p.add_argument("--truth-epoch", type=float, default=None, metavar="MONOTONIC_S",
                   help="count the truth file's t from this time.monotonic() value (CLOCK_MONOTONIC, "
                   "one clock for every process of a machine) instead of the mock's start")
    p.add_argument("--signing-key", default=None, metavar="HEX", help="MAVLink 2 signing key, 64 hex digits (32 bytes)")
    p.add_argument("--require-signing", action="store_true", help="with --signing-key: drop unsigned input")
    p.add_argument("--log-level", default="INFO", type=str.upper,
                   choices=["DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"],
                   help="INFO logs transitions (modes, peers, texts); WARNING only dropped-input reports")
    # argparse takes "-3,0" (a spawn south of home) or "-33.9,151.2,20" for an option name, as
    # it only recognises plain negative numbers; teach it number lists (no flag looks like one).
    p._negative_number_matcher = re.compile(r"^-\.?\d[\d.,eE+-]*$")
    return p


def _floats(text: str, count: int, flag: str, what: str) -> list[float]:
    parts = text.split(",")
    if len(parts) != count:
        raise UsageError(f"{flag} must be {what}; got {text!r}")
    try:
        values = [float(x) for x in parts]
    except ValueError:
        raise UsageError(f"{flag} must be {what} (numbers); got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"{flag} values must be finite; got {text!r}")
    return values


def _check_ports(flag: str, base: int, count: int) -> None:
    if not 1 <= base or base + count - 1 > 65535:
        raise UsageError(f"{flag} must leave room for {count} ports within 1..65535; got {base}")


def config_from_args(args: argparse.Namespace) -> ServerConfig:
    """Validate parsed arguments into a ``ServerConfig``.

    Raises:
        UsageError: with a message naming the flag, the rule and the value.
    """
    if not 1 <= args.count <= 254:
        raise UsageError(f"--count must be 1..254; got {args.count}")
    if not 1 <= args.sysid or args.sysid + args.count - 1 > 254:
        raise UsageError(f"--sysid must keep FIRST..FIRST+N-1 within 1..254; got {args.sysid} with --count {args.count}")
    home = DEFAULT_HOME
    if args.home is not None:
        lat, lon, alt = _floats(args.home, 3, "--home", "LAT,LON,ALT")
        if not (-90 < lat < 90 and -180 <= lon <= 180):
            raise UsageError(f"--home latitude must be in (-90, 90) and longitude in [-180, 180]; got {args.home!r}")
        home = GeoOrigin(lat, lon, alt)
    spawns: list[tuple[float, float]] = []
    if args.spawn is not None:
        if len(args.spawn) != args.count:
            raise UsageError(f"--spawn needs one N,E pair per vehicle ({args.count}); got {len(args.spawn)}")
        for text in args.spawn:
            n, e = _floats(text, 2, "--spawn", "N,E")
            spawns.append((n, e))
    _check_ports("--onboard-port", args.onboard_port, args.count)
    _check_ports("--bind-port", args.bind_port, args.count)
    _check_ports("--gcs-bind-port", args.gcs_bind_port, args.count)
    if not args.no_gcs:
        _check_ports("--gcs-port", args.gcs_port, 1)
    if args.truth_epoch is not None and not math.isfinite(args.truth_epoch):
        raise UsageError(f"--truth-epoch must be a finite number of seconds; got {args.truth_epoch}")
    params: dict[str, float] = {}
    for text in args.param:
        try:
            name, value = parse_param_assignment(text)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        params[name] = value
    key: bytes | None = None
    if args.signing_key is not None:
        try:
            key = bytes.fromhex(args.signing_key)
        except ValueError:
            raise UsageError(f"--signing-key must be hex digits; got {args.signing_key!r}") from None
        if len(key) != 32:
            raise UsageError(f"--signing-key must be 32 bytes (64 hex digits); got {len(key)} bytes")
    if args.require_signing and key is None:
        raise UsageError("--require-signing needs --signing-key")
    return ServerConfig(
        count=args.count,
        first_sysid=args.sysid,
        home=home,
        spawns_ne_m=tuple(spawns),
        onboard_port=args.onboard_port,
        bind_port=args.bind_port,
        gcs_port=None if args.no_gcs else args.gcs_port,
        gcs_bind_port=args.gcs_bind_port,
        kinematics=Kinematics(args.kinematics),
        seed=args.seed,
        params=params,
        truth_path=args.truth,
        truth_epoch_s=args.truth_epoch,
        signing_key=key,
        require_signing=args.require_signing,
    )


def run(config: ServerConfig) -> int:
    """Serve ``config`` until SIGINT or SIGTERM. Returns the exit code."""
    server = MockServer(config)

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        server.stop()

    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            server.start()
        except OSError as exc:
            print(f"error: {exc.strerror or exc}", file=sys.stderr)  # names the port or file
            return 1
        cfg = config
        log.info(
            "serving %d vehicle(s), sysid %d..%d; onboard link binds 127.0.0.1:%d.. sends to :%d..; %s",
            cfg.count, cfg.first_sysid, cfg.first_sysid + cfg.count - 1, cfg.bind_port, cfg.onboard_port,
            "no GCS link" if cfg.gcs_port is None else f"GCS link binds :{cfg.gcs_bind_port}.. sends to :{cfg.gcs_port}",
        )
        if cfg.first_sysid <= 245 <= cfg.first_sysid + cfg.count - 1:
            log.warning("sysid 245 is MAVSDK's own ground-station id: MAVSDK clients will not see "
                        "vehicle %d (docs/px4-facts.md §1)", 245 - cfg.first_sysid)
        server.run()
        log.info("stopped")
        return 0
    finally:
        server.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``mock-vehicle``; returns the process exit code (0, 1 or 2)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse prints its message; keep main() returning the code
        return int(exc.code) if isinstance(exc.code, int) else 2
    try:
        config = config_from_args(args)
    except UsageError as exc:
        parser.print_usage(sys.stderr)
        print(f"mock-vehicle: error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return run(config)


if __name__ == "__main__":
    sys.exit(main())
