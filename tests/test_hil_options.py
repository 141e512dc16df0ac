"""Every ``drillbench hil`` / ``can-hub`` / ``emulate-drive`` option is checked before the drive is
enabled, with a message naming the option and the value, and a refused start leaves no run folder
(issue 15 item 11).

"Before the drive is enabled" is observed on the bus: a recorder on the run's virtual channel must
see no RPDO1 (the master's controlword) and no NMT start from a refused run.
"""

import socket
from pathlib import Path

import pytest

from bench.cli import main as cli_main
from bench.errors import DrillbenchError
from hil.rig import load_rig
from hil.run import hil_run

REPO = Path(__file__).resolve().parents[1]
RIG = load_rig("paper-rig")
RPDO1 = 0x200 + RIG.drive.node_id


def assert_refused_before_enable(tmp_path, recorder, match, **options):
    out = tmp_path / "run"
    with pytest.raises(DrillbenchError, match=match):
        hil_run(out_dir=out, plant="rigid", make_plots=False, **options)
    assert RPDO1 not in recorder.ids and 0x000 not in recorder.ids, "the drive was commanded"
    assert list(tmp_path.iterdir()) == [], "a refused start left a folder behind"


@pytest.mark.parametrize("duration, match", [
    (0.0, r"duration.* must be > 0, got 0\.0"),
    (-2.0, r"duration.* must be > 0, got -2\.0"),
    (float("nan"), r"duration.* must be a finite number, got nan"),
    (float("inf"), r"duration.* must be a finite number, got inf"),
    (0.001, r"duration 0\.001 s is shorter than 10 control periods of 10 ms"),
])
def test_bad_duration_is_refused_before_the_drive_is_enabled(recorded_bus, tmp_path, duration, match):
    cfg, recorder = recorded_bus
    assert_refused_before_enable(tmp_path, recorder, match, bus=cfg, duration_s=duration)


@pytest.mark.parametrize("cycles, match", [
    (0, r"watchdog cycles.* must be > 0, got 0"),
    (-3, r"watchdog cycles.* must be > 0, got -3"),
    (2.5, r"watchdog cycles.* must be an integer, got 2\.5"),
])
def test_bad_watchdog_cycles_are_refused_not_replaced_by_the_default(recorded_bus, tmp_path, cycles, match):
    cfg, recorder = recorded_bus
    assert_refused_before_enable(tmp_path, recorder, match, bus=cfg, duration_s=1.0, watchdog_cycles=cycles)


@pytest.mark.parametrize("rocks, match", [
    ("granite@3", r"--rocks entry 'granite@3': expected TIME:ROCK"),
    ("1:granit", r"--rocks entry '1:granit': unknown rock 'granit'"),
    ("nan:granite", r"--rocks entry 'nan:granite': expected TIME:ROCK with TIME >= 0 s"),
    ("-1:granite", r"--rocks entry '-1:granite': expected TIME:ROCK with TIME >= 0 s"),
    ("2:granite,1:marble", r"--rocks entry '1:marble': times must increase \(1 s after 2 s\)"),
])
def test_bad_rock_schedule_is_refused_before_the_drive_is_enabled(recorded_bus, tmp_path, rocks, match):
    cfg, recorder = recorded_bus
    assert_refused_before_enable(tmp_path, recorder, match, bus=cfg, duration_s=1.0, rocks=rocks)


def test_rocks_for_an_external_drive_are_refused(recorded_bus, tmp_path):
    cfg, recorder = recorded_bus
    assert_refused_before_enable(tmp_path, recorder, r"--rocks.*emulated drive", bus=cfg, emulate=False,
                                 duration_s=1.0, rocks="1:granite")


@pytest.mark.parametrize("options, match", [
    (dict(emulate=False), r"virtual clock is for the in-process emulated drive only"),
    (dict(realtime=True), r"--virtual-clock and --realtime exclude each other"),
    (dict(rig="paper-rig-odrive"), r"odrive-cansimple drive starts each cycle with its own sample"),
])
def test_a_virtual_clock_where_it_cannot_run_is_refused(recorded_bus, tmp_path, options, match):
    cfg, recorder = recorded_bus
    assert_refused_before_enable(tmp_path, recorder, match, bus=cfg, duration_s=1.0, virtual_clock=True, **options)


def test_bus_open_failure_leaves_no_run_folder(tmp_path):
    with socket.socket() as s:          # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "run"
    with pytest.raises(DrillbenchError, match=f"no socketcand hub at 127.0.0.1:{port}"):
        hil_run(bus={"interface": "socketcand", "channel": "can0", "host": "127.0.0.1", "port": port},
                out_dir=out, duration_s=1.0, make_plots=False)
    assert list(tmp_path.iterdir()) == []


def test_no_drive_answering_leaves_no_run_folder(recorded_bus, tmp_path):
    cfg, recorder = recorded_bus
    out = tmp_path / "run"
    with pytest.raises(DrillbenchError, match="no heartbeat from CANopen node 1"):
        hil_run(bus=cfg, emulate=False, out_dir=out, duration_s=1.0, make_plots=False)
    assert list(tmp_path.iterdir()) == []


def test_existing_output_folder_is_refused_before_the_drive_is_enabled(recorded_bus, tmp_path):
    cfg, recorder = recorded_bus
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("earlier run")
    with pytest.raises(DrillbenchError, match="exists and is not empty"):
        hil_run(bus=cfg, out_dir=out, duration_s=1.0, plant="rigid", make_plots=False)
    assert RPDO1 not in recorder.ids and (out / "keep.txt").read_text() == "earlier run"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


@pytest.mark.parametrize("argv, match", [
    (["hil", "--duration", "nan"], "duration.* must be a finite number, got nan"),
    (["hil", "--duration", "0.001"], "shorter than 10 control periods"),
    (["hil", "--watchdog-cycles", "0"], "watchdog cycles.* must be > 0"),
    (["hil", "--rocks", "granite@3"], "expected TIME:ROCK"),
    (["can-hub", "--port", "99999"], "port must be a TCP port number 0-65535, got 99999"),
    (["emulate-drive", "--duration", "-1"], "duration.* must be > 0"),
    (["emulate-drive", "--rocks", "granite@3"], "expected TIME:ROCK"),
])
def test_command_line_reports_bad_options_as_one_line_errors(tmp_path, capsys, argv, match):
    try:            # refused by the command (DrillbenchError) or by argparse (SystemExit): both exit 2
        code = cli_main([*argv, *(["--out", str(tmp_path / "run")] if argv[0] == "hil" else [])])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert f"drillbench {argv[0]}: error:" in err and pytest.importorskip("re").search(match, err), err
    assert list(tmp_path.iterdir()) == []
