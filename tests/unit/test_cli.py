"""`swarmlink validate` and `swarmlink sim` as a user runs them: output, files, exit codes."""

from __future__ import annotations

import csv
import json
import logging
import subprocess
import sys
import time
from pathlib import Path


from swarmlink.cli import main

ROOT = Path(__file__).resolve().parents[2]
FIG3 = str(ROOT / "missions" / "paper-fig3.yaml")


def test_validate_prints_a_preflight_summary(capsys):
    assert main(["validate", FIG3]) == 0
    out = capsys.readouterr().out
    for fact in ("vehicles: 3", "relative_position", "planar", "max speed 1 m/s", "obstacles: 1"):
        assert fact in out


def test_validate_reports_an_invalid_mission_with_file_line_and_field(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(Path(FIG3).read_text().replace("max_speed: 1.0", "max_speed: -1.0"))
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {bad}:")
    assert "control.max_speed" in err and "got -1" in err
    assert "Traceback" not in err


def test_sim_json_is_exactly_one_object_with_the_contract_fields(capsys):
    assert main(["sim", FIG3, "--json"]) == 0
    out = capsys.readouterr().out
    summary = json.loads(out)  # one object, nothing else on stdout
    assert set(summary) == {"converged", "time_s", "final_V", "max_speed", "min_obstacle_clearance",
                            "min_inter_agent_distance", "final_positions"}
    assert summary["converged"] is True
    assert summary["final_V"] < 0.01
    assert 0 < summary["max_speed"] <= 1.0
    assert summary["min_obstacle_clearance"] > 0
    assert set(summary["final_positions"]) == {"r1", "r2", "r3"}
    assert all(len(v) == 3 for v in summary["final_positions"].values())


def test_sim_writes_trace_and_plot(tmp_path, capsys):
    trace, plot = tmp_path / "t.csv", tmp_path / "p.png"
    assert main(["sim", FIG3, "--trace", str(trace), "--plot", str(plot), "-q"]) == 0
    with trace.open() as stream:
        rows = list(csv.DictReader(stream))
    assert list(rows[0]) == ["t", "id", "north", "east", "down", "v_north", "v_east", "v_down", "V"]
    assert {r["id"] for r in rows} == {"r1", "r2", "r3"}
    assert float(rows[0]["north"]) == -9.0 and float(rows[0]["t"]) == 0.0
    assert float(rows[-1]["V"]) < 0.01
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plot.stat().st_size > 20_000


def test_sim_exits_1_when_the_mission_does_not_converge(tmp_path, capsys):
    short = tmp_path / "short.yaml"
    short.write_text(Path(FIG3).read_text().replace("timeout_s: 120", "timeout_s: 2"))
    assert main(["sim", str(short), "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["converged"] is False


def test_sim_refuses_an_unwritable_trace_before_flying(tmp_path, capsys):
    assert main(["sim", FIG3, "--trace", str(tmp_path / "no" / "such" / "dir.csv")]) == 2
    err = capsys.readouterr().err
    assert "cannot write the trace" in err and "folder exists" in err


def test_console_script_runs_as_a_user_would(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "swarmlink", "sim", FIG3], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "paper-fig3: converged" in proc.stdout
    assert "sim t=" in proc.stderr  # progress, on stderr so stdout stays clean
    missing = subprocess.run([sys.executable, "-m", "swarmlink", "sim", str(tmp_path / "nope.yaml")],
                             capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2
    assert "error:" in missing.stderr and "Traceback" not in missing.stderr
    usage = subprocess.run([sys.executable, "-m", "swarmlink", "fly"], capture_output=True, text=True,
                           timeout=60)
    assert usage.returncode == 2 and "--help" in usage.stderr


def test_plot_places_a_distance_formation_onto_where_the_swarm_ended():
    """The drawn target triangle must lie on the final positions (turned or mirrored)."""
    import numpy as np

    from swarmlink.mission import load_mission
    from swarmlink.report import aligned_targets
    from swarmlink.sim import simulate

    mission = load_mission(ROOT / "missions" / "paper-fig5.yaml")
    result = simulate(mission)
    final = np.array([result.final_positions_ned_m[v] for v in mission.ids])
    placed = aligned_targets(mission, final)
    # As close as the formation the swarm ended in (its error is within the tolerance, metres).
    assert np.abs(placed - final).max() < 2 * mission.formation_error_m(mission.convergence.tolerance)


def test_agent_refuses_inconsistent_vehicle_flags_before_connecting_anything(capsys):
    cases = [
        (["--vehicle", "r1", "--vehicle", "r1"], "each vehicle may be named once"),
        (["--vehicle", "r1", "--vehicle", "r2", "--mavlink", "udpin://127.0.0.1:1"],
         "--mavlink: give it once per --vehicle (2 times) or not at all; got 1"),
        (["--vehicle", "r1", "--vehicle", "r2", "--sysid", "1", "--sysid", "2", "--sysid", "3"],
         "--sysid: give it once per --vehicle (2 times) or not at all; got 3"),
        (["--vehicle", "r1", "--vehicle", "r2", "--backend", "mavsdk"],
         "--backend mavsdk flies one vehicle per process"),
        (["--vehicle", "r1", "--vehicle", "uav-9"], "--vehicle uav-9: no such vehicle"),
    ]
    for flags, reason in cases:
        assert main(["agent", "--mission", FIG3, *flags]) == 2, flags
        err = capsys.readouterr().err
        assert err.startswith("error: ") and reason in err, (flags, err)
        assert "Traceback" not in err


def test_a_run_folder_holding_an_earlier_runs_flight_logs_is_refused(tmp_path, capsys):
    # Flight logs are appended, so a second run there would mix two flights into its summary.
    earlier = tmp_path / "run"
    earlier.mkdir()
    (earlier / "flight-r1.csv").write_text("t,phase\n0.0,formation\n")
    assert main(["run", FIG3, "--json", "--run-dir", str(earlier)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith(f"error: --run-dir {earlier} holds an earlier run's "
                                        "flight logs (flight-r1.csv)"), err
    assert (earlier / "flight-r1.csv").read_text() == "t,phase\n0.0,formation\n"  # untouched
    assert sorted(p.name for p in earlier.iterdir()) == ["flight-r1.csv"]  # nothing started


def test_a_mission_without_origin_is_refused_for_real_vehicles(capsys):
    # Each real vehicle has its own home; a frame at PX4 SITL's default home would be far off.
    distance = str(ROOT / "missions" / "distance-3d.yaml")  # it has no origin
    assert main(["agent", "--mission", distance, "--vehicle", "d1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {distance}: origin: missing;") and "--origin" in err, err
    assert main(["run", distance, "--no-mock", "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "origin: a mission flown on real vehicles (--no-mock)" in err, err
    # With --origin, or on the launcher's own vehicles, it is not refused (checked without flying).
    from swarmlink.launcher import RunOptions, check_options
    from swarmlink.mission import load_mission
    check_options(load_mission(distance), RunOptions())


def test_run_refuses_fewer_than_one_vehicle_per_process(capsys):
    for value in ("0", "-2", "two"):
        assert main(["run", FIG3, "--vehicles-per-process", value]) == 2, value
        assert "--vehicles-per-process: must be a whole number >= 1" in capsys.readouterr().err


def test_the_default_port_layout_fits_any_swarm_up_to_the_sysid_limit():
    from swarmlink.launcher import (MOCK_BIND_PORT_BASE, ONBOARD_PORT_BASE, RunOptions,
                                    mock_bind_base)

    for n in (2, 40, 41, 100, 254):
        bind = mock_bind_base(RunOptions(), n)
        onboard = range(ONBOARD_PORT_BASE, ONBOARD_PORT_BASE + n)
        assert not set(onboard) & set(range(bind, bind + n)), n
        assert bind == (MOCK_BIND_PORT_BASE if n <= 40 else ONBOARD_PORT_BASE + n)
    assert mock_bind_base(RunOptions(mock_bind_port_base=20000), 254) == 20000  # asked for
    # An onboard base far above 14580 keeps the default bind base, if the ranges miss.
    assert mock_bind_base(RunOptions(onboard_port_base=30000), 100) == MOCK_BIND_PORT_BASE


def test_a_unicycle_mission_flies_the_mock_as_px4_sitl_flies_it():
    # PX4 SITL flies unicycles as quadcopters steered by forward speed and yaw rate, behind PX4's
    # velocity control; the PX4-like mock must too, or it hides that lag (paper-fig5 took 4.9 s
    # on the ideal unicycle, 9-10 s on PX4 SITL). --kinematics ideal keeps the ideal unicycle.
    from swarmlink.launcher import RunOptions, mock_kinematics
    from swarmlink.mission import load_mission

    fig5 = load_mission(ROOT / "missions" / "paper-fig5.yaml")
    assert mock_kinematics(fig5, RunOptions()) == "px4"
    assert mock_kinematics(fig5, RunOptions(kinematics="ideal")) == "unicycle"
    fig3 = load_mission(FIG3)
    assert mock_kinematics(fig3, RunOptions()) == "px4"
    assert mock_kinematics(fig3, RunOptions(kinematics="ideal")) == "ideal"


def test_usage_errors_and_help_are_exit_codes_of_main_not_exceptions(capsys):
    # Embedders call main() and read its code, as with mock_vehicle's main().
    assert main(["run"]) == 2
    assert "the following arguments are required: MISSION" in capsys.readouterr().err
    assert main(["no-such-command"]) == 2
    assert main(["sim", "--help"]) == 0
    assert "usage: swarmlink sim" in capsys.readouterr().out


def test_a_mission_after_mock_param_values_is_the_mission_not_a_parameter():
    from swarmlink.cli import build_parser
    parse = build_parser().parse_args
    args = parse(["run", "--mock-param", "MPC_ACC_HOR=2", "MPC_XY_VEL_MAX=5", "m.yaml"])
    assert (args.mission, args.mock_param) == (None, ["MPC_ACC_HOR=2", "MPC_XY_VEL_MAX=5"])
    assert args.mission_after_mock_params == "m.yaml"  # main() takes it as the MISSION


def test_run_takes_a_mission_after_mock_param_and_refuses_a_bad_parameter_first(tmp_path, capsys):
    run_dir = tmp_path / "run"
    for params, reason in ((["A=1"], "--mock-param: A: unknown parameter"),
                           (["MPC_ACC_HOR=fast"], "--mock-param: MPC_ACC_HOR: value must be a number"),
                           (["MPC_ACC_HOR"], "--mock-param: must be NAME=VALUE; got 'MPC_ACC_HOR'")):
        # The mission last, after the values: it is read (the error is about the parameter).
        assert main(["run", "--run-dir", str(run_dir), "--mock-param", *params, FIG3]) == 2
        out, err = capsys.readouterr()
        assert err.startswith(f"error: {reason}"), err
        assert not any(run_dir.iterdir())  # refused before anything started
    # MISSION first: a bare value after the parameters is still one, and refused as before.
    assert main(["run", FIG3, "--run-dir", str(run_dir), "--mock-param", "MPC_ACC_HOR=2",
                 "oops"]) == 2
    assert "--mock-param: must be NAME=VALUE; got 'oops'" in capsys.readouterr().err


def test_an_agent_given_a_bad_zenoh_config_or_endpoint_exits_2_before_flying(tmp_path, capsys):
    bad = tmp_path / "bad.json5"
    bad.write_text("{ not json5 ")
    base = ["agent", "--mission", FIG3, "--vehicle", "r1", "--origin", "47.0,8.0,400", "--insecure"]
    assert main([*base, "--zenoh-config", str(bad)]) == 2
    assert f"error: zenoh config {bad}:" in capsys.readouterr().err
    assert main([*base, "--zenoh-connect", "nonsense"]) == 2
    assert "error: --zenoh-connect endpoint ['nonsense']" in capsys.readouterr().err


def test_a_flag_whose_extra_is_not_installed_exits_2_saying_what_to_install(tmp_path, capsys,
                                                                            monkeypatch):
    import importlib.util
    real = importlib.util.find_spec
    missing = {"matplotlib", "mavsdk"}  # as after a plain `pip install swarmlink`
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name in missing else real(name, *a))
    plot, trace = tmp_path / "out.png", tmp_path / "out.csv"
    assert main(["sim", FIG3, "--plot", str(plot), "--trace", str(trace)]) == 2
    err = capsys.readouterr().err
    assert "--plot needs matplotlib" in err and "pip install 'swarmlink[plot]'" in err, err
    assert not plot.exists() and not trace.exists()  # refused before any output was made
    assert main(["run", FIG3, "--backend", "mavsdk", "--run-dir", str(tmp_path / "run")]) == 2
    assert "pip install 'swarmlink[mavsdk]'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    assert main(["agent", "--mission", FIG3, "--vehicle", "r1", "--origin", "47.0,8.0,400",
                 "--backend", "mavsdk", "--insecure"]) == 2
    assert "--backend mavsdk needs mavsdk" in capsys.readouterr().err
    # Without those flags nothing asks for them: the simulator and the plain run still work.
    assert main(["sim", FIG3, "--json"]) == 0


def test_every_log_line_has_its_time_and_whose_it_is_in_both_formats(capsys):
    import re
    import threading

    from swarmlink.cli import _setup_logging, build_parser

    log = logging.getLogger("swarmlink.test_cli")
    bus_log = logging.LoggerAdapter(log, {"agent": "r3"})  # how the bus names its lines
    try:
        for fmt in ("plain", "json"):
            _setup_logging(build_parser().parse_args(
                ["agent", "--mission", FIG3, "--vehicle", "r1", "--vehicle", "r2",
                 "--log-format", fmt]))
            log.warning("from the process")
            worker = threading.Thread(target=log.warning, args=("from r2's thread",),
                                      name="agent-r2")
            worker.start()
            worker.join()
            bus_log.warning("from the bus")
            lines = capsys.readouterr().err.splitlines()
            assert len(lines) == 3, lines
            if fmt == "json":
                entries = [json.loads(line) for line in lines]
                assert [e["agent"] for e in entries] == ["r1..r2", "r2", "r3"]
                assert all(abs(e["t"] - time.time()) < 60 for e in entries), entries
                assert [e["level"] for e in entries] == ["WARNING"] * 3
            else:
                stamp = r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d{3}"
                for line, who, text in zip(lines, ("r1..r2", "r2", "r3"),
                                           ("from the process", "from r2's thread", "from the bus")):
                    assert re.fullmatch(rf"{stamp} WARNING \[{re.escape(who)}\] "
                                        rf"swarmlink\.test_cli: {text}", line), line
        _setup_logging(build_parser().parse_args(["sim", FIG3]))
        log.warning("x")
        assert "WARNING [sim] swarmlink.test_cli: x" in capsys.readouterr().err
    finally:
        logging.getLogger().handlers[:] = []
