"""PX4 SITL build folders, runnable bin folders, PX4's instance lock and ``swarmlink run``'s
refusals of ``--px4-sitl`` before anything starts (no PX4 is run here: see tests/px4/)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from swarmlink import px4_sitl
from swarmlink.cli import main
from swarmlink.geo import GeodeticPoint
from swarmlink.px4_sitl import Px4BuildError, find_px4_build, prepare_bin_dir

ROOT = Path(__file__).resolve().parents[2]
FIG3 = str(ROOT / "missions" / "paper-fig3.yaml")
SWARM30 = str(ROOT / "missions" / "swarm-30.yaml")


def make_build(root: Path, *, flattened: bool = False) -> Path:
    """A folder shaped like ``build/px4_sitl_default``: an executable bin/px4, two px4-NAME
    commands (links, or plain files naming px4 as a copy without links has them), etc/."""
    (root / "bin").mkdir(parents=True)
    (root / "etc" / "init.d-posix").mkdir(parents=True)
    (root / "etc" / "init.d-posix" / "rcS").write_text("#!/bin/sh\n")
    px4 = root / "bin" / "px4"
    px4.write_text("#!/bin/sh\necho px4 \"$@\"\n")
    px4.chmod(0o755)
    for name in ("px4-param", "px4-commander"):
        if flattened:
            (root / "bin" / name).write_text("px4")
        else:
            (root / "bin" / name).symlink_to("px4")
    (root / "bin" / "px4-alias.sh").write_text("alias param='px4-param'\n")
    return root


def test_a_build_folder_is_described_with_its_commands(tmp_path):
    build = find_px4_build(make_build(tmp_path / "b"))
    assert build.binary == tmp_path / "b" / "bin" / "px4"
    assert build.etc == tmp_path / "b" / "etc"
    assert build.commands == ("px4-commander", "px4-param")


@pytest.mark.parametrize("remove, missing", [
    ("bin/px4", "missing bin/px4"),
    ("etc/init.d-posix/rcS", "missing etc/init.d-posix/rcS"),
])
def test_a_folder_that_is_not_a_build_is_refused_naming_what_is_missing(tmp_path, remove, missing):
    root = make_build(tmp_path / "b")
    (root / remove).unlink()
    with pytest.raises(Px4BuildError, match=f"--px4-sitl {root}: not a PX4 SITL build: {missing}"):
        find_px4_build(root)


def test_a_missing_folder_and_a_binary_that_cannot_run_are_refused(tmp_path):
    with pytest.raises(Px4BuildError, match="no such folder"):
        find_px4_build(tmp_path / "nowhere")
    root = make_build(tmp_path / "b")
    (root / "bin" / "px4").chmod(0o644)
    if os.access(root / "bin" / "px4", os.X_OK):
        pytest.skip("running as a user who may execute anything")
    with pytest.raises(Px4BuildError, match="is not executable"):
        find_px4_build(root)


@pytest.mark.parametrize("flattened", [False, True])
def test_the_run_bin_folder_links_every_command_to_the_builds_binary(tmp_path, flattened):
    build = find_px4_build(make_build(tmp_path / "b", flattened=flattened))
    bin_dir = prepare_bin_dir(build, tmp_path / "run" / "px4-bin")
    prepare_bin_dir(build, bin_dir)  # a second run over the same folder is fine
    assert os.readlink(bin_dir / "px4") == str(build.binary)
    for name in build.commands:
        assert os.readlink(bin_dir / name) == "px4"
    # A command started by name runs the build's binary (PX4 looks beside argv[0]).
    out = subprocess.run([str(bin_dir / "px4-param"), "show"], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "px4 show"
    assert (bin_dir / "px4-alias.sh").read_text() == "alias param='px4-param'\n"


def test_the_instance_environment_boots_sih_at_the_home_in_real_time():
    from swarmlink.geo import GeodeticPoint

    env = px4_sitl.instance_env(GeodeticPoint(-33.8568, 151.2153, 12.5),
                                {"PATH": "/bin", "PX4_SIM_SPEED_FACTOR": "4"})
    assert env["PX4_SYS_AUTOSTART"] == "10040" and env["PX4_SIMULATOR"] == "sihsim"
    assert env["PX4_SIM_MODEL"] == "sihsim_quadx"
    assert (float(env["PX4_HOME_LAT"]), float(env["PX4_HOME_LON"]), float(env["PX4_HOME_ALT"])) \
        == (-33.8568, 151.2153, 12.5)
    assert "PX4_SIM_SPEED_FACTOR" not in env and env["PATH"] == "/bin"


def test_a_running_instance_is_recognised_by_its_lock():
    k = 9  # PX4's lock path is fixed; instance 9 is used by no test that runs PX4
    lock = Path(f"/tmp/px4_lock-{k}")
    if px4_sitl.instance_running(k):
        pytest.skip(f"a PX4 instance {k} is running on this machine")
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""
            import fcntl, os, sys
            fd = os.open({str(lock)!r}, os.O_RDWR | os.O_CREAT, 0o666)
            fcntl.lockf(fd, fcntl.LOCK_EX)
            print("locked", flush=True)
            sys.stdin.read()
        """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        assert px4_sitl.instance_running(k)
    finally:
        holder.communicate("", timeout=10)
    assert not px4_sitl.instance_running(k)  # the lock dies with its holder, the file stays


def test_a_taken_port_of_an_instance_is_named():
    k = 9
    name, port = "SIH truth", px4_sitl.TRUTH_PORT_BASE + k
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            pytest.skip(f"port {port} is in use on this machine")
        assert f"{name} {port}" in px4_sitl.taken_ports(k)
    assert f"{name} {port}" not in px4_sitl.taken_ports(k)


def run_refusal(argv, capsys):
    """``swarmlink run ...`` must exit 2 before starting anything; returns stderr."""
    code = main(["run", *argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    return err


def test_run_refuses_a_px4_folder_that_is_not_a_build(tmp_path, capsys):
    err = run_refusal([FIG3, "--px4-sitl", str(tmp_path), "--run-dir", str(tmp_path / "run")],
                      capsys)
    assert f"--px4-sitl {tmp_path}: not a PX4 SITL build: missing bin/px4" in err
    assert not (tmp_path / "run" / "pids.json").exists()  # nothing started


def test_run_refuses_px4_options_that_cannot_work(tmp_path, capsys):
    build = str(make_build(tmp_path / "b"))
    assert "PX4 SITL flies at most 10 vehicles" in run_refusal([SWARM30, "--px4-sitl", build], capsys)
    assert "always sends to port 14540 + k" in run_refusal(
        [FIG3, "--px4-sitl", build, "--mavlink-port-base", "20000"], capsys)
    assert "not allowed with argument" in run_refusal([FIG3, "--px4-sitl", build, "--no-mock"], capsys)


def test_run_refuses_parameters_for_vehicles_it_does_not_have_and_bad_ones(tmp_path, capsys):
    build = str(make_build(tmp_path / "b"))
    assert "--px4-param sets parameters of PX4 SITL instances: use it with --px4-sitl DIR" in \
        run_refusal([FIG3, "--px4-param", "MPC_LAND_SPEED=1.2"], capsys)
    assert "for PX4 SITL's use --px4-param NAME=VALUE" in run_refusal(
        [FIG3, "--px4-sitl", build, "--mock-param", "MPC_LAND_SPEED=1.2"], capsys)
    assert "--mock-param sets parameters of the mock vehicles, and this run has none" in \
        run_refusal([FIG3, "--no-mock", "--mock-param", "MPC_LAND_SPEED=1.2"], capsys)
    for bad, why in (("mpc_land_speed=1", "not NAME=VALUE with a PX4 parameter name"),
                     ("MPC_LAND_SPEED", "not NAME=VALUE"),
                     ("A_NAME_LONGER_THAN_16=1", "at most 16 characters"),
                     ("MPC_LAND_SPEED=fast", "the value must be a finite number; got 'fast'"),
                     ("MPC_LAND_SPEED=nan", "finite number")):
        err = run_refusal([FIG3, "--px4-sitl", build, "--px4-param", bad], capsys)
        assert f"--px4-param: {bad!r}" in err and why in err, err


def test_parameters_reach_each_instance_through_px4s_environment_over_the_shells_own():
    # A user who exported PX4_PARAM_NAME (as for PX4's own make px4_sitl) keeps it; a
    # --px4-param of the same name wins.
    env = px4_sitl.instance_env(GeodeticPoint(*px4_sitl.DEFAULT_HOME),
                                {"PATH": "/bin", "PX4_PARAM_OLD": "3",
                                 "PX4_PARAM_MPC_LAND_SPEED": "0.7"},
                                params=("MPC_LAND_SPEED=1.5", "COM_DISARM_LAND=0.5"))
    assert {k: v for k, v in env.items() if k.startswith("PX4_PARAM_")} == {
        "PX4_PARAM_OLD": "3", "PX4_PARAM_MPC_LAND_SPEED": "1.5",
        "PX4_PARAM_COM_DISARM_LAND": "0.5"}
    assert env["PATH"] == "/bin"


DATA = Path(__file__).resolve().parent / "data"


def test_a_px4_console_that_lost_its_simulated_sensors_is_named_with_them(tmp_path):
    """Consoles of a real consensus-3d run on PX4 SITL on a loaded two-core machine: instance 3
    lost its barometer and compass at take-off (SIH starved), instance 0 flew normally."""
    (tmp_path / "px4-3.out").write_bytes((DATA / "px4-console-sensors-lost.out").read_bytes())
    (tmp_path / "px4-0.out").write_bytes((DATA / "px4-console-healthy.out").read_bytes())
    assert px4_sitl.sensors_lost(tmp_path) == {"px4-3": ["Baro 0", "Compass 0"]}
    hint = px4_sitl.sensors_lost_hint(tmp_path)
    assert hint is not None and "px4-3: Baro 0, Compass 0" in hint and "fewer vehicles" in hint


def test_consoles_that_lost_nothing_give_no_hint(tmp_path):
    (tmp_path / "px4-0.out").write_bytes((DATA / "px4-console-healthy.out").read_bytes())
    assert px4_sitl.sensors_lost(tmp_path) == {}
    assert px4_sitl.sensors_lost_hint(tmp_path) is None
    assert px4_sitl.sensors_lost_hint(tmp_path / "no-such-run") is None


def test_a_px4_param_the_build_lacks_is_named_from_its_console():
    """The console of a real instance: this build has no IMU_GYRO_FFT_EN (PX4 said so at boot)."""
    console = (DATA / "px4-console-healthy.out").read_text()
    params = ("IMU_GYRO_FFT_EN=1", "MPC_LAND_SPEED=1.2")
    assert px4_sitl.params_not_found(console, params) == ["IMU_GYRO_FFT_EN"]
    assert px4_sitl.params_not_found(console, ("MPC_LAND_SPEED=1.2",)) == []
