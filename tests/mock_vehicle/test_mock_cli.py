"""The ``mock-vehicle`` command line: argument errors (exit 2), clean shutdown (exit 0), ports,
system ids, spawn points and the ``--truth`` ground-truth file, run as a real subprocess."""

from __future__ import annotations

import json
import math
import os
import signal
import time
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from _mavclient import MavClient, wait_until
from ports import free_udp_port_block
from pymavlink.dialects.v20 import development as M

from mock_vehicle.__main__ import main

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--count", "0"], "--count must be 1..254"),
        (["--sysid", "254", "--count", "2"], "--sysid must keep"),
        (["--home", "47,8"], "--home must be LAT,LON,ALT"),
        (["--home", "95,8,0"], "--home latitude"),
        (["--count", "2", "--spawn", "0,0"], "--spawn needs one N,E pair per vehicle"),
        (["--spawn", "0;0"], "--spawn must be N,E"),
        (["--param", "NOPE=1"], "NOPE: unknown parameter"),
        (["--param", "MIS_TAKEOFF_ALT=high"], "must be a number"),
        (["--signing-key", "abc"], "--signing-key must be hex"),
        (["--signing-key", "00" * 16], "must be 32 bytes"),
        (["--require-signing"], "--require-signing needs --signing-key"),
        (["--bind-port", "65535", "--count", "2"], "--bind-port must leave room"),
        (["--truth-epoch", "nan"], "--truth-epoch must be a finite number"),
    ],
)
def test_bad_arguments_exit_2_with_a_clear_message(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_negative_coordinates_parse():
    from mock_vehicle.__main__ import build_parser, config_from_args

    args = build_parser().parse_args(["--count", "2", "--spawn", "-3,0", "0,-6.5", "--home", "-33.9,151.2,-2"])
    cfg = config_from_args(args)
    assert cfg.spawns_ne_m == ((-3.0, 0.0), (0.0, -6.5))
    assert (cfg.home.lat_deg, cfg.home.lon_deg, cfg.home.alt_m) == (-33.9, 151.2, -2.0)


@pytest.mark.parametrize("argv", [["--kinematics", "boat"], ["--gcs-port", "1", "--no-gcs"], ["--count", "x"]])
def test_argparse_errors_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "error:" in capsys.readouterr().err


class Proc:
    def __init__(self, argv: list[str], tmp: Path) -> None:
        self.err_path = tmp / "stderr.txt"
        with open(self.err_path, "wb") as err:
            self.p = subprocess.Popen([sys.executable, "-m", "mock_vehicle", *argv], cwd=REPO,
                                      stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                                      start_new_session=True)

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 5.0) -> int | None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, sig)
            try:
                return self.p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait(timeout_s)
                return None
        return self.p.returncode

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[object]:
    procs: list[Proc] = []

    def start(*argv: str) -> Proc:
        d = tmp_path / f"p{len(procs)}"
        d.mkdir()
        proc = Proc(list(argv), d)
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        proc.stop(signal.SIGKILL)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_two_vehicles_on_px4_style_ports_then_clean_exit(spawn, tmp_path, sig):
    clients = [MavClient(), MavClient()]
    gcs = MavClient()
    try:
        # the clients must sit on onboard-port + k; rebinding them onto a free block
        onboard = free_udp_port_block(2)
        for k, c in enumerate(clients):
            c.sock.close()
            c.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            c.sock.bind(("127.0.0.1", onboard + k))
            c.sock.setblocking(False)
        bind = free_udp_port_block(2, set(range(onboard, onboard + 2)))
        gcs_bind = free_udp_port_block(2, set(range(onboard, onboard + 2)) | set(range(bind, bind + 2)))
        truth = tmp_path / "truth.jsonl"
        proc = spawn("--count", "2", "--sysid", "21", "--onboard-port", str(onboard), "--bind-port", str(bind),
                     "--gcs-port", str(gcs.port), "--gcs-bind-port", str(gcs_bind), "--spawn", "3,0", "0,-6",
                     "--truth", str(truth), "--param", "MIS_TAKEOFF_ALT=1.5", "--log-level", "INFO")
        for k, c in enumerate(clients):  # vehicle k sends its onboard link to onboard-port + k
            hb = c.wait_for("HEARTBEAT", 5.0, sysid=21 + k, what=f"heartbeat of sysid {21 + k}\n{proc.stderr()}")
            assert hb.get_srcComponent() == 1
        hbs = gcs.wait_for("HEARTBEAT", 3.0, sysid=22)  # GCS links send to --gcs-port
        assert hbs.autopilot == M.MAV_AUTOPILOT_PX4
        c = clients[1]
        c.target = ("127.0.0.1", bind + 1)  # ... and listen on bind-port + k
        mark = c.mark()
        c.send(M.MAVLink_param_request_read_message(22, 1, b"MIS_TAKEOFF_ALT", -1))
        assert c.wait_for("PARAM_VALUE", 2.0, mark).param_value == 1.5
        records = wait_until(lambda: len([ln for ln in truth.read_text().splitlines() if ln]) >= 20
                             and truth.read_text(), 5.0, "20 truth records")
        rows = [json.loads(line) for line in records.splitlines()[:20]]
        assert set(rows[0]) == {"t", "sysid", "north", "east", "down", "v_north", "v_east", "v_down", "yaw",
                                "mode", "armed", "landed"}
        by_id = {r["sysid"]: r for r in rows}
        assert (by_id[21]["north"], by_id[21]["east"]) == (3.0, 0.0)  # spawn offsets, home frame
        assert (by_id[22]["north"], by_id[22]["east"]) == (0.0, -6.0)
        assert by_id[22]["mode"] == "AUTO.LOITER" and by_id[22]["armed"] is False and by_id[22]["landed"] is True
        times = sorted({r["t"] for r in rows if r["sysid"] == 21})
        gaps = [b - a for a, b in zip(times, times[1:])]
        assert all(abs(g - 0.1) < 0.05 for g in gaps), gaps  # 10 Hz
        assert proc.stop(sig) == 0
        assert "Traceback" not in proc.stderr()
    finally:
        for c in [*clients, gcs]:
            c.close()


def test_port_in_use_is_a_runtime_error_exit_1(spawn):
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", 0))
    try:
        port = blocker.getsockname()[1]
        proc = spawn("--bind-port", str(port), "--onboard-port", str(free_udp_port_block(1)), "--no-gcs")
        assert proc.p.wait(10) == 1
        assert f"cannot bind 127.0.0.1:{port}" in proc.stderr() and "Traceback" not in proc.stderr()
    finally:
        blocker.close()


def test_unicycle_vehicle_flies_along_its_heading_via_cli(spawn, tmp_path):
    c = MavClient()
    try:
        bind = free_udp_port_block(1, {c.port})
        truth = tmp_path / "truth.jsonl"
        proc = spawn("--onboard-port", str(c.port), "--bind-port", str(bind), "--no-gcs", "--kinematics",
                     "unicycle", "--truth", str(truth), "--param", "MIS_TAKEOFF_ALT=1", "MPC_TKO_SPEED=3")
        c.target = ("127.0.0.1", bind)
        c.wait_for("HEARTBEAT", 5.0, what=f"heartbeat\n{proc.stderr()}")
        mark = c.mark()
        c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, (1,))
        c.command_long(M.MAV_CMD_NAV_TAKEOFF)
        c.wait_for("CURRENT_MODE", 4.0, mark, lambda m: m.custom_mode == 0x03040000 and
                   len(c.acks(M.MAV_CMD_NAV_TAKEOFF, mark)) == 1)
        # MAVSDK's body mask: vx (and a lateral vy that a unicycle ignores) plus yaw rate
        def body() -> None:
            c.send(M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_BODY_NED, 0x5C7, 0, 0, 0, 1.0, 1.0, 0, 0, 0, 0, 0, 0.3))
        body()
        c.command_long(M.MAV_CMD_DO_SET_MODE, (1, 6, 0))
        c.wait_for("CURRENT_MODE", 2.0, mark, lambda m: m.custom_mode == 0x00060000, poll=body)
        wait_until(lambda: (c.latest("LOCAL_POSITION_NED").x ** 2 + c.latest("LOCAL_POSITION_NED").y ** 2) > 1.0,
                   5.0, "moved 1 m", pump=body)
        for line in truth.read_text().splitlines()[-5:]:
            r = json.loads(line)
            speed = math.hypot(r["v_north"], r["v_east"])
            if speed > 0.2:  # velocity points along the heading
                assert abs(math.remainder(math.atan2(r["v_east"], r["v_north"]) - r["yaw"], 2 * math.pi)) < 0.05
        assert proc.stop() == 0
    finally:
        c.close()


def test_unwritable_truth_file_is_exit_1(spawn, tmp_path):
    bad = tmp_path / "no_such_dir" / "truth.jsonl"
    proc = spawn("--bind-port", str(free_udp_port_block(1)), "--onboard-port", str(free_udp_port_block(1)), "--no-gcs",
                 "--truth", str(bad))
    assert proc.p.wait(10) == 1
    assert "cannot write --truth" in proc.stderr() and "Traceback" not in proc.stderr()


def test_truth_times_count_from_the_given_epoch(spawn, tmp_path):
    # swarmlink run passes its launch time, so the mock's truth and SIH's share one clock.
    truth = tmp_path / "truth.jsonl"
    onboard = free_udp_port_block(1)
    bind = free_udp_port_block(1, {onboard})
    epoch = time.monotonic() - 100.0
    proc = spawn("--onboard-port", str(onboard), "--bind-port", str(bind), "--no-gcs",
                 "--truth", str(truth), "--truth-epoch", f"{epoch:.6f}")
    text = wait_until(lambda: truth.exists() and truth.read_text().strip(), 10.0, "a truth record")
    first = json.loads(text.splitlines()[0])["t"]
    assert 100.0 <= first <= time.monotonic() - epoch + 0.1, first
    assert proc.stop(signal.SIGINT) == 0
