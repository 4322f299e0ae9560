"""Real PX4 SITL vehicles on this machine: the build folder, one instance's ports, files and boot.

Owns what it takes to run PX4's own SITL binary with its in-process simulator SIH
(``sihsim_quadx``) as a swarm vehicle: checking a build folder (``bin/px4`` and ``etc``, as
``make px4_sitl_default`` leaves them in ``build/px4_sitl_default``), making a runnable ``bin``
folder, the environment and command line of instance k, and the checks before it starts (its
ports, PX4's per-instance lock). It starts nothing itself (``run_startup.py`` does, through
``processes.py``) and speaks no MAVLink (the ground truth that SIH streams is read by
``transport/px4_truth.py``).

PX4 SITL fixes everything per instance number k (``etc/init.d-posix/px4-rc.mavlink``,
``px4-rc.sihsim`` and ``platforms/posix/src/px4/common/main.cpp`` in PX4's source):

==============================  ===============  ==============================================
what                            PX4 binds        PX4 sends to
==============================  ===============  ==============================================
onboard / API link (the agent)  14580 + k        127.0.0.1:14540 + k (the agent's ``udpin``)
GCS link                        18570 + k        127.0.0.1:14550 (QGroundControl, every k)
payload and gimbal links        14280 + k,       14030 + k, 13280 + k
                                13030 + k
SIH display link                19450 + k        127.0.0.1:19410 + k: HIL_STATE_QUATERNION at
                                                 25 Hz, SIH's true state (our ground truth)
==============================  ===============  ==============================================

System id k + 1 (``MAV_SYS_ID``), home from ``PX4_HOME_LAT``/``LON``/``ALT``, a lock
``/tmp/px4_lock-k`` and a socket ``/tmp/px4-sock-k`` while it runs, parameters, logs and
dataman in its working folder. From instance 10 on, PX4's rcS sends every onboard link to the
one port 14549, so at most ``MAX_INSTANCES`` vehicles can each have their own agent port.
"""

from __future__ import annotations

import errno
import fcntl
import math
import os
import re
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from .errors import SwarmlinkError
from .geo import GeodeticPoint

__all__ = [
    "DEFAULT_HOME",
    "MAX_INSTANCES",
    "ONBOARD_REMOTE_PORT_BASE",
    "TRUTH_PORT_BASE",
    "SIH_LINK_PORT_BASE",
    "Px4BuildError",
    "Px4Build",
    "find_px4_build",
    "prepare_bin_dir",
    "instance_ports",
    "taken_ports",
    "instance_running",
    "instance_argv",
    "instance_env",
    "params_not_found",
    "parse_param_assignment",
    "sensors_lost",
    "sensors_lost_hint",
]

DEFAULT_HOME: Final = (47.397742, 8.545594, 488.0)
"""PX4 SITL's default home (lat deg, lon deg, alt m AMSL), where an instance boots without
``PX4_HOME_*``; swarmlink's mission origin when a mission names none (``agent.DEFAULT_ORIGIN``,
``run_options.PX4_SITL_HOME``)."""
MAX_INSTANCES: Final = 10
"""Instances 0..9 each send their onboard link to their own port (14540 + k)."""
ONBOARD_REMOTE_PORT_BASE: Final = 14540
"""Instance k's onboard (API) link sends to 127.0.0.1:(this + k): the agent listens there."""
TRUTH_PORT_BASE: Final = 19410
"""Instance k's SIH display link sends HIL_STATE_QUATERNION to 127.0.0.1:(this + k)."""
SIH_LINK_PORT_BASE: Final = 19450
"""Instance k's SIH display link listens on this + k (where requests for it go)."""
SIH_AIRFRAME: Final = "10040"
"""``SYS_AUTOSTART`` of ``sihsim_quadx``: a quadcopter in PX4's in-process simulator."""
_LOCK_PATH: Final = "/tmp/px4_lock-{k}"  # fixed in PX4's main.cpp, whatever TMPDIR says


class Px4BuildError(SwarmlinkError, ValueError):
    """A ``--px4-sitl`` folder is not a PX4 SITL build (a usage error: exit 2)."""


@dataclass(frozen=True)
class Px4Build:
    """A PX4 SITL build folder."""

    root: Path
    binary: Path
    """``bin/px4``: the one executable; every ``px4-NAME`` command is this binary by another name."""
    etc: Path
    """``etc``: the ROMFS with ``init.d-posix/rcS``, passed as ``-d``."""
    commands: tuple[str, ...]
    """The ``px4-NAME`` commands the startup script calls (from ``bin/``)."""


def find_px4_build(path: str | os.PathLike[str]) -> Px4Build:
    """Check that ``path`` holds a PX4 SITL build and describe it.

    Raises:
        Px4BuildError: naming the folder and what is missing or wrong.
    """
    root = Path(path).expanduser().absolute()
    if not root.is_dir():
        raise Px4BuildError(f"--px4-sitl {path}: no such folder (give a PX4 build folder, e.g. "
                            "PX4-Autopilot/build/px4_sitl_default)")
    binary, etc = root / "bin" / "px4", root / "etc"
    missing = [str(p.relative_to(root)) for p in (binary, etc / "init.d-posix" / "rcS")
               if not p.exists()]
    if missing:
        raise Px4BuildError(f"--px4-sitl {root}: not a PX4 SITL build: missing "
                            f"{' and '.join(missing)} (build it with `make px4_sitl_default` "
                            "and give build/px4_sitl_default)")
    if not os.access(binary, os.X_OK):
        raise Px4BuildError(f"--px4-sitl {root}: {binary} is not executable")
    commands = tuple(sorted(p.name for p in (root / "bin").iterdir()
                            if p.name.startswith("px4-") and p.name != "px4-alias.sh"))
    return Px4Build(root=root, binary=binary, etc=etc, commands=commands)


def prepare_bin_dir(build: Px4Build, dest: Path) -> Path:
    """Make ``dest`` a runnable ``bin`` folder for ``build`` and return it.

    PX4's startup script calls its modules by name (``param``, ``commander`` ...: aliases of
    ``px4-NAME``), and PX4 finds them beside the binary it was started as. A build has them as
    symbolic links to ``px4``; a copied build may have lost the links (plain files naming
    ``px4``) or be read-only, so every run gets its own links to the build's binary.
    """
    dest.mkdir(parents=True, exist_ok=True)
    links = {"px4": build.binary, **{name: Path("px4") for name in build.commands}}
    for name, target in links.items():
        link = dest / name
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(target)
    alias = build.root / "bin" / "px4-alias.sh"
    if alias.exists():
        (dest / "px4-alias.sh").write_bytes(alias.read_bytes())
    return dest


def instance_ports(k: int) -> dict[str, int]:
    """The UDP ports instance ``k`` needs free on 127.0.0.1, by what they are for."""
    return {
        "agent onboard": ONBOARD_REMOTE_PORT_BASE + k,
        "PX4 onboard": 14580 + k,
        "PX4 GCS link": 18570 + k,
        "PX4 payload link": 14280 + k,
        "PX4 gimbal link": 13030 + k,
        "SIH truth": TRUTH_PORT_BASE + k,
        "PX4 SIH link": SIH_LINK_PORT_BASE + k,
    }


def taken_ports(k: int) -> list[str]:
    """``"NAME PORT"`` for each port of instance ``k`` that something already holds."""
    taken = []
    for name, port in instance_ports(k).items():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.bind(("127.0.0.1", port))
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE:
                    raise
                taken.append(f"{name} {port}")
    return taken


def instance_running(k: int) -> bool:
    """Whether a PX4 instance ``k`` runs on this machine (it holds ``/tmp/px4_lock-k``)."""
    try:
        fd = os.open(_LOCK_PATH.format(k=k), os.O_RDWR)
    except FileNotFoundError:
        return False
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.lockf(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def instance_argv(build: Px4Build, bin_dir: Path, k: int) -> list[str]:
    """The command line of instance ``k``, run from its own working folder."""
    return [str(bin_dir / "px4"), "-i", str(k), "-d", str(build.etc)]


def parse_param_assignment(text: str) -> tuple[str, str]:
    """``NAME=VALUE`` for a PX4 parameter (``run --px4-param``): a PX4 name (capitals, digits
    and underscores, at most 16 characters) and a finite number.

    Raises:
        ValueError: what is wrong, naming ``text``.
    """
    name, sep, value = text.partition("=")
    if not sep or not _PARAM_NAME.fullmatch(name):
        raise ValueError(f"{text!r} is not NAME=VALUE with a PX4 parameter name (capitals, digits "
                         "and _, at most 16 characters), e.g. MPC_LAND_SPEED=1.2")
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not math.isfinite(number):
        raise ValueError(f"{text!r}: the value must be a finite number; got {value!r}")
    return name, value.strip()


_PARAM_NAME = re.compile(r"[A-Z][A-Z0-9_]{0,15}")


def params_not_found(console_text: str, params: tuple[str, ...]) -> list[str]:
    """The names of ``params`` (``NAME=VALUE``) that a PX4 console says it has no parameter
    for ("ERROR [param] Parameter NAME not found.": a misspelt name, or one this build lacks),
    which PX4 then boots without."""
    names = [text.partition("=")[0] for text in params]
    return [name for name in names if f"Parameter {name} not found" in console_text]


def instance_env(home: GeodeticPoint, base: dict[str, str] | None = None,
                 params: tuple[str, ...] = ()) -> dict[str, str]:
    """The environment of an instance booted at ``home`` (on the ground, SIH quadcopter), with
    ``params`` (``NAME=VALUE``, ``parse_param_assignment``) set at boot: PX4's startup script
    sets every ``PX4_PARAM_NAME`` of its environment (``etc/init.d-posix/rcS``). Ones already
    in ``base`` are kept, as PX4's own ``make px4_sitl`` keeps them; ``params`` override them."""
    env = dict(os.environ if base is None else base)
    for text in params:
        name, value = parse_param_assignment(text)
        env[f"PX4_PARAM_{name}"] = value
    env.pop("PX4_SIM_SPEED_FACTOR", None)  # real time: the agents and the failsafes run on it
    env.update({
        "PX4_SYS_AUTOSTART": SIH_AIRFRAME,
        "PX4_SIMULATOR": "sihsim",
        "PX4_SIM_MODEL": "sihsim_quadx",
        "PX4_HOME_LAT": f"{home.lat_deg:.8f}",
        "PX4_HOME_LON": f"{home.lon_deg:.8f}",
        "PX4_HOME_ALT": f"{home.alt_m:.3f}",
    })
    return env


#: What PX4's health checks print when a simulated sensor has fallen silent, e.g. "Preflight
#: Fail: No valid data from Baro 0": SIH keeps its 250 Hz sensor loop in wall time, and on a
#: machine whose cores are busy it misses it (PX4 then fails the preflight checks, or lands
#: blind in flight). Seen on a two-core machine with six PX4 instances and six agents.
SENSOR_LOST_TEXT: Final = "No valid data from "


def sensors_lost(run_dir: Path) -> dict[str, list[str]]:
    """Per PX4 console in ``run_dir`` (``px4-K``), the simulated sensors it said fell silent,
    in the order first said (``SENSOR_LOST_TEXT``); consoles that said none are left out."""
    lost: dict[str, list[str]] = {}
    for console in sorted(run_dir.glob("px4-*.out")):
        try:
            text = console.read_text(errors="replace")
        except OSError:
            continue
        sensors: list[str] = []
        for line in text.splitlines():
            at = line.find(SENSOR_LOST_TEXT)
            if at >= 0:
                sensor = line[at + len(SENSOR_LOST_TEXT):].strip()
                if sensor and sensor not in sensors:
                    sensors.append(sensor)
        if sensors:
            lost[console.stem] = sensors
    return lost


def sensors_lost_hint(run_dir: Path) -> str | None:
    """What to tell a user whose PX4 SITL run failed, if a PX4 instance lost its simulated
    sensors (``sensors_lost``); None if none did."""
    lost = sensors_lost(run_dir)
    if not lost:
        return None
    which = "; ".join(f"{name}: {', '.join(sensors)}" for name, sensors in lost.items())
    return (f"PX4's simulator stopped feeding sensors ({which}): SIH keeps its sensor loop in "
            "wall time and misses it when the machine's cores are busy. Close other work or "
            "fly fewer vehicles, and run again")
