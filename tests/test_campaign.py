"""drillbench campaign: the programme, its refusals before the drive is enabled, the speed PI, the emulated
rig with a hidden rock, and end-to-end campaigns on the in-process emulated drive (virtual bus)."""

from __future__ import annotations

import argparse
import json
import math
import shutil

import can
import numpy as np
import pytest

from bench.cli import main
from bench.errors import DatabaseError
from bench.ingest.fit import find_plateaus, fit_run, read_samples
from bench.model.rocks import NO_CONTACT, Rock, default_database_path, load_database
from hil.campaign import (
    CampaignError,
    CampaignSpeedController,
    Programme,
    check_programme,
    min_hold_s,
    programme_from_profile,
    run_campaign,
)
from hil.drive import Feedback
from hil.emulated_rock import CampaignPlant, RigFriction, load_rock_file
from hil.emulator_plant import RigidPlant
from hil.rig import load_rig

# a rock that is not in the database (between granite and marble), at rig scale
HIDDEN = Rock("basalt", T_C=0.0400, T_S=0.0620, omega_S=0.50, sigma_2=0.0020)
# covers the hidden rock's Stribeck region (0.08 rad/s = 0.16 omega_S) and beyond (2.5 rad/s = 5 omega_S)
SPEEDS = "2.5,1.5,1.0,0.7,0.5,0.35,0.25,0.15,0.08"
HOLD_S = 1.3
COMPRESSION = 2.0        # SYNC every 5 ms of wall time; the SYNC-clocked plant keeps the rig's 10 ms


def rock_file(tmp_path, rock=HIDDEN):
    path = tmp_path / f"{rock.name}.toml"
    path.write_text(f"[rocks.{rock.name}]\nT_C = {rock.T_C}\nT_S = {rock.T_S}\nomega_S = {rock.omega_S}\n"
                    f"sigma_2 = {rock.sigma_2}\nlubricant = \"water\"\n")
    return path


@pytest.fixture
def database(tmp_path):
    path = tmp_path / "rocks.toml"
    shutil.copy(default_database_path(), path)
    return path


# ------------------------------------------------------------------ the programme


def test_default_programme_follows_the_paper_and_covers_every_database_rock():
    rig = load_rig("paper-rig")
    programme = programme_from_profile(rig)
    check_programme(programme, rig)
    speeds = np.array(programme.speeds_rad_s)
    for rock in load_database():
        # what fit_stribeck needs to identify omega_S: a plateau at or below omega_S/sqrt(2), one at or above 1.5 omega_S
        assert speeds.min() <= rock.omega_S / math.sqrt(2) and speeds.max() >= 1.5 * rock.omega_S, rock.name
    plateaus = programme.plateaus
    assert {np.sign(p.omega_rad_s) for p in plateaus} == {1.0, -1.0}
    assert len(plateaus) == 2 * len(speeds)
    # fastest first in each direction: never a breakaway at a slow plateau
    positive = [p.omega_rad_s for p in plateaus if p.omega_rad_s > 0]
    assert positive == sorted(positive, reverse=True)
    assert 15 * 60 <= 2 * programme.duration_s <= 25 * 60      # "about 20 minutes per sample", with its no-load run
    assert programme.no_load_run


def test_programme_knots_hold_each_plateau_and_ramp_within_the_acceleration():
    programme = Programme(speeds_rad_s=(2.0, 0.5, 0.1), hold_s=2.0, max_accel_rad_s2=4.0)
    t, w, plateaus = programme.knots()
    for p in plateaus:
        inside = np.linspace(p.t_start_s, p.t_end_s, 7)
        assert np.allclose(np.interp(inside, t, w), p.omega_rad_s)
        assert p.t_end_s - p.t_start_s == pytest.approx(2.0)
    assert np.max(np.abs(np.diff(w) / np.diff(t))) <= 4.0 + 1e-9
    assert w[0] == w[-1] == 0.0


@pytest.mark.parametrize("change, message", [
    (dict(speeds_rad_s=(60.0, 2.0, 1.0)), "beyond what rig paper-rig can run"),
    (dict(speeds_rad_s=(2.0, 1.0, 0.001)), "too slow"),
    (dict(hold_s=0.5), "too short to settle"),
    (dict(speeds_rad_s=(2.0, 1.0)), "needs at least 6"),
    (dict(max_accel_rad_s2=100.0), "inertia torque"),
])
def test_check_programme_refuses_what_the_rig_or_the_fit_cannot_do(change, message):
    base = Programme(speeds_rad_s=(2.0, 1.0, 0.5, 0.2), hold_s=2.0)
    with pytest.raises(CampaignError, match=message):
        check_programme(Programme(**{**base.__dict__, **change}), load_rig("paper-rig"))
    assert min_hold_s() > 0.9    # the fit's smoothing + steadiness window + shortest plateau alone


def test_profile_campaign_table_errors_name_the_field(tmp_path):
    text = (default_database_path().parent / "rigs" / "paper-rig.toml").read_text()
    bad = tmp_path / "bad-rig.toml"
    bad.write_text(text.replace('directions = ["positive", "negative"]', 'directions = ["up"]'))
    with pytest.raises(DatabaseError, match="campaign.directions"):
        programme_from_profile(load_rig(bad))


@pytest.mark.parametrize("case", ["overspeed", "short hold", "NaN hold", "NaN time compression",
                                  "virtual clock and time compression", "rock in database",
                                  "files exist", "no hidden rock", "resume on an interrupted no-load run"])
def test_refused_before_the_drive_is_enabled(tmp_path, database, case):
    out = tmp_path / "out"
    kwargs = dict(out_dir=out, speeds=SPEEDS, hold_s=HOLD_S, emulate_rock=HIDDEN, plant="rigid",
                  database=database, time_compression=COMPRESSION)
    rock = "basalt"
    if case == "overspeed":
        kwargs["speeds"] = "55," + SPEEDS
    elif case == "short hold":
        kwargs["hold_s"] = 0.6
    elif case == "NaN hold":                    # what --plateau-seconds nan gives (argparse's float)
        kwargs["hold_s"] = float("nan")
    elif case == "NaN time compression":
        kwargs["time_compression"] = float("nan")
    elif case == "virtual clock and time compression":     # the free-running clock has no period to compress
        kwargs["virtual_clock"] = True
    elif case == "rock in database":
        rock = "granite"
    elif case == "files exist":
        out.mkdir()
        (out / "basalt.csv").write_text("time_s,omega_rad_s,current_A\n")
    elif case == "no hidden rock":
        kwargs["emulate_rock"] = None
    else:
        out.mkdir()
        (out / "basalt-noload.csv").write_text("time_s,omega_rad_s,current_A\n")
        (out / "basalt-noload.toml").write_text('rock = "none"\nrun_complete = false\nplateaus_complete = 3\n')
        kwargs["no_load"] = False
    listener = can.Bus(interface="virtual", channel="drillbench")
    try:
        with pytest.raises(CampaignError):
            run_campaign(rock, on_session=lambda *a: pytest.fail("the drive was enabled"), **kwargs)
        assert listener.recv(0.2) is None          # not a single frame: no emulator, no master
    finally:
        listener.shutdown()
    if case == "files exist":
        assert (out / "basalt.csv").read_text() == "time_s,omega_rad_s,current_A\n"   # not overwritten


# ------------------------------------------------------------------ the speed PI and the emulated rig


def test_speed_pi_holds_plateaus_and_its_torque_is_the_friction():
    """Closed loop with the rig's one period of command delay against the rigid plant: on every plateau
    after the settling time the speed is inside the fit's steadiness band and the mean air-gap torque is
    the rock's friction at that speed (the integrator found it)."""
    rig = load_rig("paper-rig")
    programme = Programme(speeds_rad_s=(2.0, 0.7, 0.3, 0.1), hold_s=2.0)
    controller = CampaignSpeedController(programme, rig)
    plant = RigidPlant(rig.plant, HIDDEN)
    h, in_flight = rig.period_s, 0.0
    t, omega, T_el = [], [], []
    omega_1 = T = 0.0
    for k in range(int(math.ceil(programme.duration_s / h)) + 2):
        fb = Feedback(omega_1=omega_1, torque=T, current=T / rig.torque_constant_Nm_per_A, status=0,
                      state="OPERATION ENABLED", timestamp=0.0, cycle=k, operating=True)
        command = controller(k * h, fb)
        omega_1, T, _ = plant.step(in_flight, h)      # the command sent after sample k acts from SYNC k+1
        in_flight = command
        t.append((k + 1) * h), omega.append(omega_1), T_el.append(T)
    t, omega, T_el = map(np.asarray, (t, omega, T_el))
    assert controller.finished
    for p in programme.plateaus:
        on = (t >= p.t_start_s + 0.3) & (t <= p.t_end_s)
        assert np.max(np.abs(omega[on] - p.omega_rad_s)) <= max(0.03 * abs(p.omega_rad_s), 2e-3)
        assert np.mean(T_el[on]) == pytest.approx(float(HIDDEN.friction(np.mean(omega[on]))), rel=2e-3)


def test_campaign_plant_adds_rig_friction_and_lifts_the_sample():
    rig = load_rig("paper-rig")
    friction = RigFriction(0.01, 8e-4)
    inner = RigidPlant(rig.plant)
    plant = CampaignPlant(inner, friction)
    plant.set_rock(HIDDEN)
    w = np.array([0.05, 0.5, 3.0])
    assert np.allclose(inner.rock.friction(w), HIDDEN.friction(w) + 0.01 + 8e-4 * w)
    plant.engage(False)
    assert np.allclose(inner.rock.friction(w), 0.01 + 8e-4 * w)       # bearing and seals only
    assert plant.rock is HIDDEN                                         # the schedule's rock is kept
    plant.set_rock(NO_CONTACT)
    plant.engage(True)
    assert np.allclose(inner.rock.friction(w), 0.01 + 8e-4 * w)


def test_rock_file_needs_exactly_one_valid_rock(tmp_path):
    assert load_rock_file(rock_file(tmp_path)) == HIDDEN
    two = tmp_path / "two.toml"
    two.write_text("[rocks.a]\nT_C = 0.01\nT_S = 0.02\nomega_S = 1.0\nsigma_2 = 0.0\n[rocks.b]\nT_C = 0.01\n")
    with pytest.raises(DatabaseError, match="exactly one"):
        load_rock_file(two)
    bad = tmp_path / "bad.toml"
    bad.write_text("[rocks.a]\nT_C = 0.03\nT_S = 0.02\nomega_S = 1.0\nsigma_2 = 0.0\n")
    with pytest.raises(DatabaseError, match="T_S"):
        load_rock_file(bad)


# ------------------------------------------------------------------ end to end on the emulated drive


@pytest.mark.slow
def test_campaign_recovers_the_hidden_rock_and_the_files_fit_identically(tmp_path, database, capsys):
    out = tmp_path / "basalt"
    code = main(["campaign", "basalt", "--emulate-rock", str(rock_file(tmp_path)), "--plant", "rigid",
                 "--speeds", SPEEDS, "--plateau-seconds", str(HOLD_S), "--virtual-clock",
                 "--out", str(out), "--database", str(database), "--add-to-database", "--json"])
    assert code == 0
    printed = capsys.readouterr().out.strip()
    fit = json.loads(printed)
    assert set(fit) == {"T_C", "T_S", "omega_S", "sigma_2", "ci95", "rmse", "n_points"}
    assert fit["T_S"] == pytest.approx(HIDDEN.T_S, rel=0.02)
    assert fit["T_C"] == pytest.approx(HIDDEN.T_C, rel=0.05)
    assert fit["omega_S"] == pytest.approx(HIDDEN.omega_S, rel=0.05)
    # the written files fit identically with drillbench fit
    assert main(["fit", str(out / "basalt.csv"), "--json"]) == 0
    assert capsys.readouterr().out.strip() == printed
    # the no-load run was subtracted: the rig's 0.010 Nm Coulomb friction is not in T_C
    side = (out / "basalt.toml").read_text()
    assert 'no_load_run = "basalt-noload.csv"' in side and 'rock = "basalt"' in side
    assert 'clock = "free-running virtual"' in side
    assert 'rock = "none"' in (out / "basalt-noload.toml").read_text()
    # the rock went through the database writer
    written = load_database(database)["basalt"]
    assert written.T_S == pytest.approx(fit["T_S"], rel=1e-5)
    assert written.provenance["no_load_run"].endswith("basalt-noload.csv")
    # the raw CAN traffic: every recorded sample answers a SYNC in the log, the commands stay in the limits
    samples = read_samples(out / "basalt.csv")
    frames = list(can.ASCReader(str(out / "basalt.asc")))
    ids = np.array([f.arbitration_id for f in frames])
    assert np.sum(ids == 0x080) >= samples["time_s"].size
    assert np.sum(ids == 0x181) >= samples["time_s"].size
    rpdo = [f for f in frames if f.arbitration_id == 0x201]
    assert rpdo and max(abs(int.from_bytes(f.data[2:4], "little", signed=True)) for f in rpdo) <= 1000
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["status"] == "complete" and summary["runs"]["loaded"]["plateaus_complete"] == 18
    # --virtual-clock reached the loop: every SYNC was stamped on the virtual clock, no deadline skipped
    for run in summary["runs"].values():
        timing = run["timing"]
        assert timing["cycle_lateness_s"]["max"] == 0.0 and timing["skipped_cycles"] == 0


def default_sigint():
    """``preexec_fn`` of a child that plays a user's Ctrl-C: SIGINT at its default disposition (a runner
    started in the background by a non-interactive shell ignores SIGINT, and its children keep that)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def plateaus_in_header(csv) -> int:
    """N of a campaign run file's first line ``# drillbench campaign: N of M plateaus complete ...``."""
    with open(csv) as fh:
        first = fh.readline()
    return int(first.split(":")[1].split()[0]) if first.startswith("# drillbench campaign:") else 0


class SignalsInLoadedRun:
    """A loop monitor that has this process sent ``count`` SIGINTs ``spacing_s`` apart (a user's repeated
    Ctrl-C, from another thread as a terminal would) once plateau ``index`` of the loaded run has begun:
    the first one stops the loop, the others land in its stop sequence."""

    def __init__(self, index, count=3, spacing_s=0.005):
        self.index, self.count, self.spacing_s, self.meta, self.thread = index, count, spacing_s, {}, None

    def _send(self):
        import os
        import signal
        import time

        for _ in range(self.count):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(self.spacing_s)

    def publish(self, record):
        import threading

        if "loaded" in self.meta.get("scenario", "") and record.get("plateau") == self.index and not self.thread:
            self.thread = threading.Thread(target=self._send)
            self.thread.start()

    def stop_requested(self):
        return None

    def finish(self, report):
        # the loop's end, still inside the campaign's signal handling: every signal is sent by now (one sent
        # after the campaign returned would meet pytest's own handler, a KeyboardInterrupt that ends the
        # test session, on a host that delays this thread long enough)
        if self.thread is not None:
            self.thread.join()


class StopInLoadedRun:
    """A loop monitor that presses stop in the loaded run once plateau ``index`` has begun."""

    def __init__(self, index):
        self.index, self.meta, self.reason = index, {}, None

    def publish(self, record):
        if "loaded" in self.meta.get("scenario", "") and record.get("plateau") == self.index:
            self.reason = "test: stop button"

    def stop_requested(self):
        return self.reason

    def finish(self, report):
        pass


@pytest.mark.slow
def test_interrupted_campaign_keeps_its_complete_plateaus_and_resumes(tmp_path, database):
    out = tmp_path / "basalt"
    speeds = "2.5,1.2,0.7,0.45,0.3,0.15,0.08"        # 7 speeds: the positive direction alone can be fitted
    kwargs = dict(out_dir=out, speeds=speeds, hold_s=HOLD_S, emulate_rock=HIDDEN, plant="rigid",
                  database=database, virtual_clock=True)      # resume logic, not timing: free-running
    result = run_campaign("basalt", monitor=StopInLoadedRun(8), **kwargs)
    assert result.status == "interrupted" and result.interrupted_run == "loaded"
    assert result.runs["no-load"]["status"] == "complete"
    loaded = result.runs["loaded"]
    assert loaded["plateaus_complete"] == 8 and loaded["plateaus_planned"] == 14
    csv = out / "basalt.csv"
    assert csv.read_text().startswith("# drillbench campaign: 8 of 14 plateaus complete (run not finished)")
    # the file ends with the last complete plateau, and the fit finds exactly those plateaus
    samples = read_samples(csv)
    eighth = Programme(speeds_rad_s=tuple(map(float, speeds.split(","))), hold_s=HOLD_S).plateaus[7]
    assert samples["time_s"][-1] <= eighth.t_end_s + 1e-6
    assert len(find_plateaus(samples["time_s"], samples["omega_rad_s"])) == 8
    partial = fit_run(csv)                 # what was recorded can be fitted: 7 positive plateaus + 1 negative
    assert partial.fit.T_S == pytest.approx(HIDDEN.T_S, rel=0.02)
    assert "test: stop button" in (result.stop or {}).get("detail", "")
    # the hint names the resume command; it re-runs the loaded run with the kept no-load run
    from bench.cli.campaign import resume_hint

    args = argparse.Namespace(rock="basalt", bus="virtual", rig="paper-rig", speeds=speeds, plateau_seconds=HOLD_S,
                              emulate_rock=None, database=None)
    hint = resume_hint(args, result)
    assert "--skip-no-load --force" in hint and f"drillbench fit {csv}" in hint
    noload_before = (out / "basalt-noload.csv").read_bytes()
    resumed = run_campaign("basalt", no_load=False, force=True, **kwargs)
    assert resumed.status == "complete", resumed.stop
    assert list(resumed.runs) == ["loaded"]
    assert (out / "basalt-noload.csv").read_bytes() == noload_before
    assert resumed.fit.subtracted_no_load
    assert resumed.fit.fit.T_S == pytest.approx(HIDDEN.T_S, rel=0.02)
    assert resumed.fit.fit.T_C == pytest.approx(HIDDEN.T_C, rel=0.05)


def _resume_command(hint: str, line: str) -> list:
    """The words after ``drillbench campaign`` on the hint's line that starts with ``line``."""
    import shlex

    (text,) = [ln for ln in hint.splitlines() if ln.strip().startswith(line)]
    return shlex.split(text.split("drillbench campaign", 1)[1])


@pytest.mark.parametrize("run", ["loaded", "no-load"])
def test_resume_hint_repeats_every_option_of_the_interrupted_campaign(tmp_path, run):
    # an interrupted campaign with every option away from its default: the printed command, parsed back by
    # the campaign's own parser, is the interrupted command with --out (the same folder), --force and the
    # no-load choice of a resume; nothing else differs (before: --plant, --time-compression, --virtual-clock,
    # --lubricant, --add-to-database, --force, --json and the live view were dropped, so a resume could
    # record the wrong lubricant or never add the rock)
    from bench.cli.campaign import configure_campaign, repeated_options, resume_hint
    from hil.campaign import CampaignResult

    parser = argparse.ArgumentParser()
    configure_campaign(parser)
    out = tmp_path / "my out"                                    # a space: the hint quotes it
    argv = ["basalt", "--bus", "loopback", "--rig", "paper-rig-odrive", "--out", str(out), "--plateau-seconds", "1.3",
            "--speeds", "2.5,1.2,0.7", "--no-load", "--add-to-database", "--database", str(tmp_path / "db.toml"),
            "--force", "--lubricant", "oil based mud", "--emulate-rock", str(tmp_path / "b.toml"), "--plant", "fmu",
            "--time-compression", "4", "--virtual-clock", "--json", "--view", "--view-port", "8123"]
    interrupted = parser.parse_args(argv)
    # every option of the parser is set away from its default here (a new option must be added to argv)
    defaults = parser.parse_args(["basalt"])
    assert [k for k, v in vars(interrupted).items() if v == vars(defaults)[k] and k != "rock"] == []
    result = CampaignResult(rock="basalt", out_dir=out, status="interrupted", interrupted_run=run,
                            stop={"reason": "interrupted", "detail": "Ctrl-C (SIGINT)"})
    result.runs[run] = {"plateaus_complete": 3, "plateaus_planned": 6, "csv": str(out / "basalt.csv")}
    hint = resume_hint(interrupted, result)
    resumed = parser.parse_args(_resume_command(hint, "resume" if run == "loaded" else "start again"))
    expected = {**vars(interrupted), "no_load": False if run == "loaded" else True, "force": True}
    assert vars(resumed) == expected
    # only what differs from the defaults is repeated
    assert repeated_options(defaults) == []
    assert repeated_options(parser.parse_args(["basalt", "--lubricant", "oil"])) == ["--lubricant", "oil"]


@pytest.mark.slow
@pytest.mark.realtime
def test_ctrl_c_to_a_campaign_with_its_live_view_keeps_the_plateaus_and_prints_the_resume_command(tmp_path,
                                                                                                  database):
    # the whole CLI path in its own process, on the wall clock: `campaign --view` serves the run; SIGINT
    # (Ctrl-C) in the loaded run ends it with a quick stop, the complete plateaus kept and the resume
    # command printed (the loaded run alone: the no-load run's Ctrl-C is the wound-up test's)
    import signal
    import subprocess
    import sys
    import time
    import urllib.request
    from pathlib import Path

    from hil_helpers import live_view_url
    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "basalt"
    speeds = "2.5,1.2,0.7,0.45,0.3,0.15,0.08"
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "campaign", "basalt", "--emulate-rock",
                             str(rock_file(tmp_path)), "--plant", "rigid", "--speeds", speeds, "--plateau-seconds",
                             str(HOLD_S), "--time-compression", str(COMPRESSION), "--out", str(out), "--database",
                             str(database), "--view", "--view-port", "0", "--skip-no-load"],
                            cwd=root, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=default_sigint)
    try:
        url = live_view_url(proc, "campaign")

        def get(path):
            with urllib.request.urlopen(url + path, timeout=10) as response:
                return json.loads(response.read())

        # readiness from the loaded run's own file, rewritten after each complete plateau: its header says
        # how many (no guess from loop times, which skipped cycles on a loaded machine stretch)
        csv, deadline = out / "basalt.csv", time.monotonic() + 240
        while not (csv.is_file() and plateaus_in_header(csv) >= 2):
            if proc.poll() is not None:
                raise AssertionError(f"the campaign ended before the signal (exit {proc.returncode}):"
                                     f" {proc.communicate()[1][-1500:]}")
            assert time.monotonic() < deadline, "the loaded run did not complete 2 plateaus within 240 s"
            time.sleep(0.05)
        # the live view serves the loaded run (a cycle without feedback, which a loaded machine has now
        # and then, publishes no omega_1: wait for one with)
        while not ((state := get("state.json"))["running"] and state["omega_1"] is not None
                   and state["T_command"] is not None):
            assert proc.poll() is None and time.monotonic() < deadline, state
            time.sleep(0.01)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "interrupted in the loaded run" in stderr and "--skip-no-load --force" in stderr
    assert f"drillbench fit {out / 'basalt.csv'}" in stderr
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["status"] == "interrupted"
    loaded = summary["runs"]["loaded"]
    assert 2 <= loaded["plateaus_complete"] < loaded["plateaus_planned"] == 14
    assert loaded["stop"]["reason"] == "interrupted" and loaded["stop"]["detail"] == "Ctrl-C (SIGINT)"
    header = (out / "basalt.csv").read_text().splitlines()[0]
    assert header.startswith(f"# drillbench campaign: {loaded['plateaus_complete']} of 14 plateaus complete")
    assert len(find_plateaus(*(lambda s: (s["time_s"], s["omega_rad_s"]))(read_samples(out / "basalt.csv")))) \
        == loaded["plateaus_complete"]


def test_ctrl_c_while_the_loaded_run_is_brought_up_disables_the_drive_and_records_the_interruption(tmp_path,
                                                                                                   database):
    # outside the loop (enable, the sample engaged): the campaign still ends as "interrupted" with its
    # record written, the no-load run kept, and the drive disabled
    out = tmp_path / "basalt"
    states = []

    def interrupt_loaded_bring_up(kind, drive, emulated):
        if kind == "loaded":
            drive.sync()
            fb = drive.read_feedback(0.5)
            states.append(fb.state if fb is not None else None)
            raise KeyboardInterrupt

    # the record and the bring-up's clean-up, not timing: on the free-running clock
    result = run_campaign("basalt", out_dir=out, speeds="2.5,1.2,0.7,0.45,0.3,0.15,0.08", hold_s=HOLD_S,
                          emulate_rock=HIDDEN, plant="rigid", database=database, virtual_clock=True,
                          on_session=interrupt_loaded_bring_up)
    assert result.status == "interrupted" and result.interrupted_run == "loaded"
    assert result.runs["no-load"]["status"] == "complete" and (out / "basalt-noload.csv").is_file()
    loaded = result.runs["loaded"]
    assert loaded["plateaus_complete"] == 0 and "brought up" in loaded["stop"]["detail"]
    assert not (out / "basalt.csv").exists()                  # nothing of the loaded run to keep
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["status"] == "interrupted" and summary["runs"]["loaded"]["plateaus_complete"] == 0
    # it was interrupted once enabled; the bring-up's clean-up disabled it again
    assert states == ["OPERATION ENABLED"]
    assert result.runs["loaded"]["can_log"].endswith("basalt.asc")
    frames = list(can.ASCReader(str(out / "basalt.asc")))
    controlwords = [int.from_bytes(f.data[:2], "little") for f in frames if f.arbitration_id == 0x201]
    assert controlwords and controlwords[-1] == 0x0000          # the last command: disable voltage
    from bench.cli.campaign import resume_hint
    hint = resume_hint(argparse.Namespace(rock="basalt", bus="virtual", rig="paper-rig", speeds=None,
                                          plateau_seconds=None, emulate_rock=None, database=None), result)
    assert "no plateau of it was complete" in hint and "drillbench fit" not in hint and "--skip-no-load" in hint


@pytest.mark.slow
@pytest.mark.realtime
def test_repeated_ctrl_c_mid_run_records_an_interruption_of_the_loaded_run_and_disables_the_drive(tmp_path,
                                                                                                  database):
    # three SIGINTs 5 ms apart in the loaded run's 5th plateau (4 complete): the first is the stop, the
    # others land in the stop sequence and are noted; the record names the interruption of the loaded run
    # (before: "while the drive was brought up"), keeps the 4 plateaus, and the drive's last command is
    # disable voltage
    out = tmp_path / "basalt"
    monitor = SignalsInLoadedRun(4)
    # on the wall clock (the signals land while the loop sleeps to its deadlines, as on the rig); the loaded
    # run alone
    result = run_campaign("basalt", monitor=monitor, out_dir=out, speeds="2.5,1.2,0.7,0.45,0.3,0.15,0.08",
                          hold_s=HOLD_S, emulate_rock=HIDDEN, plant="rigid", database=database,
                          time_compression=COMPRESSION, no_load=False)
    assert result.status == "interrupted" and result.interrupted_run == "loaded"
    stop = result.runs["loaded"]["stop"]
    assert stop["reason"] == "interrupted" and stop["detail"] == "Ctrl-C (SIGINT)", stop
    monitor.thread.join()
    assert set(stop.get("signals_noted", [])) <= {"SIGINT"} and len(stop.get("signals_noted", [])) <= 2
    assert result.runs["loaded"]["plateaus_complete"] == 4
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["status"] == "interrupted" and summary["stop"]["detail"] == "Ctrl-C (SIGINT)"
    assert plateaus_in_header(out / "basalt.csv") == 4
    frames = list(can.ASCReader(str(out / "basalt.asc")))
    controlwords = [int.from_bytes(f.data[:2], "little") for f in frames if f.arbitration_id == 0x201]
    assert 0x0002 in controlwords and controlwords[-1] == 0x0000   # quick stop, then disable voltage


def test_ctrl_c_during_the_fit_keeps_campaign_json_and_names_the_fit(tmp_path, database, monkeypatch):
    # a real SIGINT to this process as the fit starts (the signal handler raises in the fit's first
    # bytecodes): the complete run is kept, campaign.json says interrupted during the fit, and the hint
    # is the fit command
    import os
    import signal

    import bench.ingest.fit as fit_module

    real_fit = fit_module.fit_run

    def fit_run_with_ctrl_c(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)
        return real_fit(*args, **kwargs)

    monkeypatch.setattr(fit_module, "fit_run", fit_run_with_ctrl_c)
    out = tmp_path / "basalt"
    result = run_campaign("basalt", no_load=False, out_dir=out, speeds="2.5,1.2,0.7,0.45,0.3,0.15,0.08",
                          hold_s=HOLD_S, emulate_rock=HIDDEN, plant="rigid", database=database,
                          virtual_clock=True, add_to_database=True)      # the fit's Ctrl-C: any clock
    assert result.status == "interrupted" and result.interrupted_run == "fit" and result.fit is None
    assert result.runs["loaded"]["status"] == "complete"
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["status"] == "interrupted" and summary["stop"]["detail"] == "Ctrl-C (SIGINT) during the fit"
    assert summary["fit"] is None and not summary["added_to_database"]
    assert "basalt" not in load_database(database).names()
    assert plateaus_in_header(out / "basalt.csv") == 14
    from bench.cli.campaign import resume_hint

    hint = resume_hint(argparse.Namespace(rock="basalt", bus="virtual", rig="paper-rig", speeds=None,
                                          plateau_seconds=None, emulate_rock=None, database=None), result)
    assert f"drillbench fit {out / 'basalt.csv'}" in hint
    samples = read_samples(out / "basalt.csv")                # the kept run is whole: all its plateaus
    assert len(find_plateaus(samples["time_s"], samples["omega_rad_s"])) == 14


def test_ctrl_c_while_the_no_load_run_is_wound_up_keeps_it_and_does_not_start_the_loaded_run(tmp_path, database,
                                                                                               monkeypatch):
    # a real SIGINT while the complete no-load run's files are written (after its loop): that run is
    # kept complete, the loaded run is not started, and the record says so (before: the signal raised
    # in the files' wind-up and the campaign ended without campaign.json)
    import os
    import signal

    from bench.cli.campaign import resume_hint
    from bench.cli.tables import campaign_report
    from hil import campaign as campaign_module

    real_close = campaign_module.RunRecorder.close

    def close_with_ctrl_c(self, complete):
        if self.csv_path.stem.endswith("-noload"):
            os.kill(os.getpid(), signal.SIGINT)
        return real_close(self, complete)

    monkeypatch.setattr(campaign_module.RunRecorder, "close", close_with_ctrl_c)
    out = tmp_path / "basalt"
    result = run_campaign("basalt", out_dir=out, speeds="2.5,1.2,0.7,0.45,0.3,0.15,0.08", hold_s=HOLD_S,
                          emulate_rock=HIDDEN, plant="rigid", database=database, virtual_clock=True)
    assert result.status == "interrupted" and result.interrupted_run == "loaded"
    assert result.runs["no-load"]["status"] == "complete" and result.runs["no-load"]["plateaus_complete"] == 14
    assert result.stop["detail"] == "Ctrl-C (SIGINT) after the no-load run was complete"
    assert not (out / "basalt.csv").exists() and plateaus_in_header(out / "basalt-noload.csv") == 14
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["status"] == "interrupted" and summary["runs"]["loaded"]["plateaus_complete"] == 0
    assert "loaded   run: 0 of 14 plateaus" in campaign_report(result)
    hint = resume_hint(argparse.Namespace(rock="basalt", bus="virtual", rig="paper-rig", speeds=None,
                                          plateau_seconds=None, emulate_rock=None, database=None), result)
    assert "--skip-no-load --force" in hint and "no plateau of it was complete" in hint
