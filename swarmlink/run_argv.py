"""The command lines of a run's children: an agent process's and the mock's, and their names.

Owns ``_agent_argv`` (``swarmlink agent`` for a group of vehicles: their endpoints, the router,
the credentials, flight logs on the run's clock, the shared origin), ``_mock_argv``
(``mock_vehicle`` hosting every vehicle on the run's ports, its truth on the run's clock),
``mock_kinematics`` (the mock's ``--kinematics``) and ``_agent_process_name``. A PX4 SITL
instance's command line and environment are ``px4_sitl.instance_argv`` / ``instance_env``.

Rules: it only builds lists of strings: it must not start anything, touch the file system, log
or print (``cli.py`` alone prints). It imports ``run_options`` and nothing else of the run.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from .mission import Mission
from .run_options import PX4_SITL_HOME, RunOptions, _loopback, mission_home, mock_bind_base
from .security.credentials import CredentialLayout

__all__ = ["mock_kinematics"]


def _agent_process_name(group: Sequence[tuple[str, str, int]]) -> str:
    """``agent-ID`` (its log is ``agent-ID.log``), or ``agents-FIRST..LAST`` for a group."""
    return f"agent-{group[0][0]}" if len(group) == 1 else f"agents-{group[0][0]}..{group[-1][0]}"


def _agent_argv(mission: Mission, options: RunOptions, group: Sequence[tuple[str, str, int]],
                router: str, run_dir: Path, t0_s: float,
                credentials: CredentialLayout | None) -> list[str]:
    argv = [options.python, "-m", "swarmlink", "agent", "--mission", os.path.abspath(mission.source)]
    for vehicle_id, url, sysid in group:
        argv += ["--vehicle", vehicle_id, "--mavlink", url, "--sysid", str(sysid)]
    argv += ["--zenoh-connect", router, "--zenoh-listen", _loopback(credentials)]
    argv += (["--insecure"] if credentials is None
             else ["--credentials", str(credentials.root.resolve())])
    if options.zenoh_config is not None:
        argv += ["--zenoh-config", os.path.abspath(options.zenoh_config)]
    # Flight logs beside the truth file's clock (s since launch): the two line up.
    argv += ["--flight-log-dir", str(run_dir), "--epoch", f"{t0_s:.6f}"]
    if options.backend is not None:
        argv += ["--backend", options.backend]
    if options.vehicle_kind != "external" and options.backend in (None, "pymavlink"):
        # The mock's and PX4 SITL's onboard links are the agent's alone: half their telemetry
        # is streams it never reads, which costs the mock and the agent CPU in a large swarm.
        argv += ["--trim-streams"]
    if mission.origin is None and options.vehicle_kind != "external":
        # The launcher's vehicles boot about PX4 SITL's home; the agents must share that origin.
        argv += ["--origin", ",".join(f"{x:.7f}" for x in PX4_SITL_HOME)]
    return argv + list(options.agent_args)


def mock_kinematics(mission: Mission, options: RunOptions) -> str:
    """The mock's ``--kinematics`` for this run. A unicycle mission on the PX4-like mock flies as
    it does on PX4 SITL: a quadcopter steered by forward speed and yaw rate, with PX4's velocity
    control behind it (its lag lets the vehicle slide off its heading while it turns, which an
    ideal unicycle never does: paper-fig5 took 4.9 s on the ideal unicycle and 9-10 s on this
    model and on PX4 SITL). ``--kinematics ideal`` keeps the ideal unicycle, what ``swarmlink
    sim`` assumes."""
    if mission.control.kinematics == "unicycle" and options.kinematics == "ideal":
        return "unicycle"
    return options.kinematics


def _mock_argv(mission: Mission, options: RunOptions, truth: Path, t0_s: float) -> list[str]:
    home = mission_home(mission)
    argv = [options.python, "-m", "mock_vehicle", "--count", str(len(mission.vehicles)),
            "--sysid", "1", "--home", f"{home.lat_deg:.7f},{home.lon_deg:.7f},{home.alt_m:.7f}",
            "--spawn", *[f"{v.start_ned_m[0]:.4f},{v.start_ned_m[1]:.4f}" for v in mission.vehicles],
            "--onboard-port", str(options.onboard_port_base),
            "--bind-port", str(mock_bind_base(options, len(mission.vehicles))),
            "--kinematics", mock_kinematics(mission, options),
            "--seed", str(options.seed), "--truth", str(truth),
            "--truth-epoch", f"{t0_s:.6f}"]  # the truth's t is then s since launch, as for PX4
    argv += ["--gcs-port", str(options.gcs_port)] if options.gcs_port is not None else ["--no-gcs"]
    if options.mock_params:
        argv += ["--param", *options.mock_params]
    return argv
