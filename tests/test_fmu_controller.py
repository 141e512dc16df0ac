"""A controller exported as an FMU (``controller.kind = "fmu"``): a speed PI compiled in the test from
examples/controller-fmu/speed_pi.c against FMPy's FMI 2.0 headers must give the ``pi`` kind's trajectory with the same
gains; without direct feedthrough its command acts one period later, as FMI defines; the torque limit
applies; an FMU error mid-run stops the run with its partial record; bad mappings are refused on load."""

from __future__ import annotations

import re

import numpy as np
import pytest
from foreign_fmus import speed_pi_fmu

from bench.errors import ScenarioError, SimulationError
from bench.paths import data_dir
from bench.sim import master
from bench.sim.columns import CONTROL_SIGNALS, FMU_OUTPUTS
from bench.sim.compare import measures_of
from bench.sim.scenario import load_scenario
from bench.sim.simulate import simulate

PAPER = (data_dir() / "scenarios" / "paper.toml").read_text()
FMU_TABLE = """[controller]
kind = "fmu"
path = "{fmu}"
[controller.parameters]
kp = {kp!r}
ki = {ki!r}
{extra_parameters}
[controller.inputs]
w_ref = "omega_ref"
w_meas = "omega_1_meas"
[controller.outputs]
tq_cmd = "T_ref"
"""


def with_controller(table: str, estimation: str = "full-state", duration: float | None = None) -> str:
    text = re.sub(r"^\[controller\]\n(?:(?!\[).*\n)*", table + "\n", PAPER, flags=re.M)
    text = re.sub(r'^estimation = .*$', f'estimation = "{estimation}"', text, flags=re.M)
    if duration is not None:
        text = re.sub(r"^duration = .*$", f"duration = {duration!r}", text, flags=re.M)
    return re.sub(r"^\[expect\]\n(?:.*\n?)*", "", text, flags=re.M)   # the paper's bounds are the adaptive's


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("controller_fmu")
    speed_pi_fmu(folder / "SpeedPI.fmu")
    speed_pi_fmu(folder / "SpeedPINoFeedthrough.fmu", feedthrough=False)
    return folder


def write(folder, name, text):
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


def fmu_scenario(folder, name="fmu", fmu="SpeedPI.fmu", kp=30.0, ki=60.0, extra_parameters="", **kw):
    table = FMU_TABLE.format(fmu=fmu, kp=kp, ki=ki, extra_parameters=extra_parameters)
    return load_scenario(write(folder, name, with_controller(table, **kw)))


@pytest.mark.parametrize("estimation", ["full-state", "measured-only"])
def test_pi_fmu_gives_the_pi_kinds_trajectory(fmus, estimation):
    scenario = fmu_scenario(fmus, name=f"fmu-{estimation}", kp=25.0, ki=40.0, estimation=estimation)
    assert scenario.controller.path == str(fmus / "SpeedPI.fmu")    # relative to the scenario file
    python = scenario.with_controller(kind="pi", kp=25.0, ki=40.0)
    theirs, ours = master.run(scenario, progress=False), master.run(python, progress=False)
    for name in ("time", *FMU_OUTPUTS, *CONTROL_SIGNALS):
        np.testing.assert_allclose(theirs.columns[name], ours.columns[name], rtol=1e-12, atol=1e-9, err_msg=name)
    assert measures_of(scenario) == "surface"       # it maps only surface signals


def test_without_feedthrough_the_command_acts_one_period_later(fmus):
    scenario = fmu_scenario(fmus, name="nofeed", fmu="SpeedPINoFeedthrough.fmu")
    record = master.run(scenario, progress=False)
    n_sub = scenario.record_size()[1]
    # one value per controller period (the record's last row holds the last period's)
    e = (record.columns["omega_ref"] - record.columns["omega_1_meas"])[:-1:n_sub]
    T_ref = record.columns["T_ref"][:-1:n_sub]
    Ts = scenario.controller_period
    # T_ref at period k is the PI law of period k - 1's error and integral: kp e[k-1] + ki Ts sum_{j<k-1} e[j]
    integral = np.concatenate([[0.0], np.cumsum(Ts * e)])[:-1]
    expected = np.concatenate([[0.0], (30.0 * e + 60.0 * integral)[:-1]])
    np.testing.assert_allclose(T_ref, expected, rtol=1e-12, atol=1e-9)
    assert np.abs(T_ref).max() > 10.0    # the setpoint step drove it


def test_torque_limit_applies(fmus):
    scenario = fmu_scenario(fmus, name="limited").with_controller(torque_limit=40.0)
    record = master.run(scenario, progress=False)
    T_ref = record.columns["T_ref"]
    assert np.abs(T_ref).max() == pytest.approx(40.0)
    unlimited = master.run(fmu_scenario(fmus, name="unlimited"), progress=False)
    assert np.abs(unlimited.columns["T_ref"]).max() > 40.0


def test_an_fmu_error_mid_run_stops_the_run_with_its_partial_record(fmus):
    scenario = fmu_scenario(fmus, name="fails", extra_parameters="fail_time = 12.0")
    with pytest.raises(SimulationError, match="controller fault") as info:
        master.run(scenario, progress=False)
    partial = info.value.partial
    assert partial["time"].iloc[-1] == pytest.approx(12.0, abs=0.02)
    assert np.isfinite(partial["T_ref"].iloc[:1150]).all()
    record = simulate(scenario, progress=False)
    assert record.status == "failed" and "controller fault" in record.error


BAD = [
    (lambda t: t.replace('w_ref = "omega_ref"', 'w_reff = "omega_ref"'),
     r"controller\.inputs\.w_reff.*no variable 'w_reff'"),
    (lambda t: t.replace('w_ref = "omega_ref"', 'w_ref = "omega_reference"'),
     r"controller\.inputs\.w_ref.*'omega_reference' is not a signal"),
    (lambda t: t.replace('w_meas = "omega_1_meas"', 'tq_cmd = "omega_1_meas"'),
     r"controller\.inputs\.tq_cmd.*causality 'output', not 'input'"),
    (lambda t: t.replace('tq_cmd = "T_ref"', 'w_ref = "T_ref"'),
     r"controller\.outputs\.w_ref.*causality 'input', not 'output'"),
    (lambda t: t.replace('tq_cmd = "T_ref"', 'tq_cmd = "T_el"'), r"controller\.outputs\.tq_cmd.*'T_el' is not a signal"),
    (lambda t: t.replace('tq_cmd = "T_ref"\n', ''), r"controller\.outputs' must map exactly one FMU output to T_ref"),
    (lambda t: t.replace("kp = 30.0", "gain = 30.0"), r"controller\.parameters\.gain.*no variable"),
    (lambda t: t.replace("kp = 30.0", "kp = 'high'"), r"controller\.parameters\.kp' must be a finite number"),
    (lambda t: t.replace('path = "SpeedPI.fmu"\n', ''), r"controller\.path' is missing"),
    (lambda t: t.replace('path = "SpeedPI.fmu"', 'path = "Other.fmu"'), r"controller\.path.*does not exist"),
    (lambda t: t.replace('w_meas = "omega_1_meas"', 'w_meas = "omega_2_est"'),
     r"controller\.inputs\.w_meas.*'omega_2_est' exists only with estimation = 'measured-only'"),
]


@pytest.mark.parametrize("change,message", BAD)
def test_bad_mappings_are_refused_on_load(fmus, change, message):
    table = change(FMU_TABLE.format(fmu="SpeedPI.fmu", kp=30.0, ki=60.0, extra_parameters=""))
    with pytest.raises(ScenarioError, match=message) as info:
        load_scenario(write(fmus, "bad", with_controller(table)))
    assert "\n" not in str(info.value)


def test_true_states_are_refused_in_measured_only_mode(fmus):
    table = FMU_TABLE.format(fmu="SpeedPI.fmu", kp=30.0, ki=60.0, extra_parameters="")
    table = table.replace('w_meas = "omega_1_meas"', 'w_meas = "omega_2"')
    with pytest.raises(ScenarioError, match=r"controller\.inputs\.w_meas.*'omega_2' exists only with "
                                            r"estimation = 'full-state'"):
        load_scenario(write(fmus, "bad2", with_controller(table, estimation="measured-only")))
    # a full-state mapping is full-state
    scenario = load_scenario(write(fmus, "full", with_controller(table)))
    assert measures_of(scenario) == "full-state"


@pytest.mark.slow
@pytest.mark.realtime
def test_pi_fmu_runs_in_hil_against_the_emulated_drive(fmus, tmp_path):
    """The controller FMU on the emulated rig drive over the virtual CAN bus: its commands are the PI law of
    the measured speeds the loop logged, scaled to the rig (torque_scale = 1 / rig scale)."""
    import uuid

    from hil.rig import load_rig
    from hil.run import hil_run

    rig = load_rig("paper-rig")
    base = (data_dir() / "scenarios" / "paper-hil.toml").read_text()
    table = FMU_TABLE.format(fmu=str(fmus / "SpeedPI.fmu"), kp=30.0, ki=60.0, extra_parameters="")
    text = re.sub(r"^\[controller\]\n(?:(?!\[).*\n)*", table + "\n", base, flags=re.M)
    scenario = load_scenario(write(tmp_path, "fmu-hil", text))
    summary = hil_run(scenario=scenario, out_dir=tmp_path / "run", plant="fmu", duration_s=3.0, make_plots=False,
                      bus={"interface": "virtual", "channel": f"t-{uuid.uuid4().hex}"})
    assert summary["setup"]["stop"] is None
    frame = __import__("pandas").read_parquet(tmp_path / "run" / "results.parquet")
    assert len(frame) > 200
    e = (frame["omega_ref"] - frame["omega_1"]).to_numpy()
    Ts = scenario.controller_period
    integral = np.concatenate([[0.0], np.cumsum(Ts * e)])[:-1]
    # clamped to the rig's rated torque, as any controller's command (hil.run.make_controller)
    assert scenario.controller.torque_limit is None
    limit = rig.rated_torque_Nm
    expected = np.clip((30.0 * e + 60.0 * integral) / rig.scale, -limit, limit)
    assert (np.abs(expected) == limit).any()     # the limit acted during the setpoint step
    # to the cycle log's rounding (six decimals)
    np.testing.assert_allclose(frame["T_ref"].to_numpy(), expected, rtol=0, atol=1e-6)
    assert frame["T_command"].abs().max() <= rig.max_torque_Nm + 1e-12
    assert abs(frame["omega_1"].iloc[-1] - 30.0) < 3.0    # the step to 30 rad/s at 1 s, followed


def test_true_states_are_refused_where_the_run_has_none(fmus):
    """A full-state mapping run behind the observer (as on the rig, where the stack is measured-only)."""
    from bench.control.stack import ControlStack
    from bench.model.plants import load_plant
    from bench.model.rocks import load_database

    table = FMU_TABLE.format(fmu="SpeedPI.fmu", kp=30.0, ki=60.0, extra_parameters="")
    scenario = load_scenario(write(fmus, "full2", with_controller(table.replace('"omega_1_meas"', '"omega_2"'))))
    stack = ControlStack(scenario, load_plant("paper"), load_database(), measured_only=True)
    with pytest.raises(ScenarioError, match=r"controller\.inputs\.w_meas: 'omega_2' is not available"):
        stack.step(0.0, 0.0, 0.0, 0.0)


def test_sweeps_vary_the_controller_fmus_parameters(fmus):
    """``controller.parameters.kp`` as an axis gives what ``controller.kp`` gives the ``pi`` kind."""
    from bench.batch.run_case import resolve_cases, run_case

    fmu_path = write(fmus, "swept", with_controller(FMU_TABLE.format(fmu="SpeedPI.fmu", kp=30.0, ki=60.0,
                                                                     extra_parameters="")))
    pi_path = write(fmus, "swept-pi", with_controller('[controller]\nkind = "pi"\nki = 60.0\n'))
    cases = resolve_cases(str(fmu_path), [{"controller.parameters.kp": 10.0}, {"controller.parameters.kp": 40.0}])
    reference = resolve_cases(str(pi_path), [{"controller.kp": 10.0}, {"controller.kp": 40.0}])
    dips = []
    for case, ref in zip(cases, reference):
        theirs, ours = run_case(case), run_case(ref)
        assert theirs["status"] == ours["status"] == "ok"
        for key, value in ours["kpis"].items():
            assert theirs["kpis"][key] == pytest.approx(value, rel=1e-9, abs=1e-12, nan_ok=True), key
        dips.append(theirs["kpis"]["max_speed_dip"])
    assert dips[0] != dips[1]


@pytest.mark.slow
@pytest.mark.realtime
def test_an_fmu_error_in_hil_ends_in_the_quick_stop(fmus, tmp_path):
    import uuid

    from hil.run import hil_run

    base = (data_dir() / "scenarios" / "paper-hil.toml").read_text()
    table = FMU_TABLE.format(fmu=str(fmus / "SpeedPI.fmu"), kp=30.0, ki=60.0, extra_parameters="fail_time = 1.5")
    text = re.sub(r"^\[controller\]\n(?:(?!\[).*\n)*", table + "\n", base, flags=re.M)
    scenario = load_scenario(write(tmp_path, "fmu-hil-fails", text))
    summary = hil_run(scenario=scenario, out_dir=tmp_path / "run", plant="fmu", duration_s=3.0, make_plots=False,
                      bus={"interface": "virtual", "channel": f"t-{uuid.uuid4().hex}"})
    stop = summary["setup"]["stop"]
    assert stop["reason"] == "error" and "controller fault" in stop["detail"], stop
    assert stop["drive_state_after_quick_stop"] == "QUICK STOP ACTIVE" and stop["quick_stop_s"] is not None
    assert stop["drive_state_after"] == "SWITCH ON DISABLED"
    frame = __import__("pandas").read_parquet(tmp_path / "run" / "results.parquet")
    # the record up to the fault: the FMU's time advances one controller period per cycle it ran, so it
    # reached its fail_time after 150 of them (the loop's time also counts the cycles a loaded host left
    # without a sample, and may be later)
    assert len(frame) == 150, (len(frame), summary["timing"])
    assert frame["time"].iloc[-1] >= 1.49
