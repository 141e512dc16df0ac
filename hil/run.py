"""``drillbench hil [SCENARIO] [--bus CONFIG] [--duration S] [--json]``: a HIL run over CAN.

Default: the time-scaled paper scenario (``data/scenarios/paper-hil.toml``) on the emulated rig
drive in this process on the virtual bus, so it runs anywhere; the emulated drive's rocks come from the
scenario's formation at rig scale, and the controller has to identify them from the measured signals.
With ``--bus loopback`` / ``--bus can0`` (or a TOML file) the drive is whatever answers on that bus
(``drillbench emulate-drive --scenario paper-hil`` or a real drive). The controller is
``make_controller``: the scenario's ControlStack (observer, adaptive tracker, PI state controller).
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import time
from pathlib import Path

import pandas as pd

from bench.control.adaptive import FALLBACK
from bench.control.stack import ControlStack
from bench.errors import ScenarioError
from bench.model.plants import PLANT_FIELDS, load_plant
from bench.model.rocks import load_database
from bench.sim.record import RunRecord
from bench.sim.runfolder import default_run_dir, run_folder
from bench.sim.scenario import load_scenario
from bench.util import signals
from bench.util.validate import check_number

from . import rt
from .bus import load_bus_config, open_bus
from .clock import FreeRunningClock
from .drive import drive_class, open_drive
from .errors import HilError
from .loop_controller import ScenarioLoopController, as_loop_controller
from .realtime import run_loop
from .rig import load_rig
from .safety import Safety

DEFAULT_SCENARIO = "paper-hil"


def rig_plant_for(scenario, rig):
    """The scenario's plant at rig scale, checked against the rig profile's own plant."""
    if scenario.plant != rig.plant_base:
        raise ScenarioError(f"scenario {scenario.name} uses plant {scenario.plant!r}, but rig {rig.name} is a"
                            f" scaled-down {rig.plant_base!r} plant (data/rigs/{rig.name}.toml, plant.base)")
    if abs(scenario.controller_period - rig.period_s) > 1e-12:
        raise ScenarioError(f"scenario {scenario.name}: controller_period {scenario.controller_period:g} s differs"
                            f" from rig {rig.name}'s control period {rig.period_s:g} s")
    plant = load_plant(scenario.plant).scaled_down(rig.scale)
    mismatch = [f for f in PLANT_FIELDS if not math.isclose(getattr(plant, f), getattr(rig.plant, f), rel_tol=1e-12)]
    if mismatch:
        raise ScenarioError(f"rig {rig.name}: plant fields {', '.join(mismatch)} do not match"
                            f" {scenario.plant}/{rig.scale:g}")
    return plant


def make_controller(scenario, rig, db=None, *, predictor: bool = True) -> ScenarioLoopController:
    """The scenario's controller on ``rig``, for ``run_loop``: ``controller(t, feedback) -> T_ref [Nm]``.

    A ``bench.control.stack.ControlStack`` on the rig plant (the scenario's plant / rig scale), torques at
    rig scale (torque_scale = 1 / rig scale), clamped to the rated torque, on measured signals only
    (omega_1 and T_el = current * k_t through the observer). ``predictor`` compensates the one period of
    command delay of the drive's timing (``hil.loop_controller``; every built-in protocol has one period).
    """
    if isinstance(scenario, (str, Path)):
        scenario = load_scenario(scenario)
    if getattr(scenario, "sensors", None) is not None and scenario.sensors.torque_sub:
        raise HilError(f"scenario {scenario.name}: [sensors] torque_sub = true, but the rig's drive reports no "
                       "string torque T_12 (a HIL run measures what the drive reports); remove it for HIL")
    plant = rig_plant_for(scenario, rig)
    stack = ControlStack(scenario, plant, db or load_database(), torque_scale=1.0 / rig.scale,
                         torque_limit=rig.rated_torque_Nm, measured_only=True, delay_predictor=predictor)
    return ScenarioLoopController(scenario, stack, rig.torque_constant_Nm_per_A, rig.torque_resolution_Nm)


def results_frame(log_path: Path, scenario, db, rock_at_sample=None) -> pd.DataFrame:
    """Per-cycle results from the cycle log, in the offline master's column names where they exist.

    Only the cycles the controller ran (feedback and a compute time; not the trip row of a safety stop,
    whose sample the controller never saw, nor the stop row). ``rock_at_sample(sample) -> name`` gives
    the rock the drive ran with (emulated drive); otherwise the scenario's formation at the cycle's time.
    """
    log = pd.read_csv(log_path)
    log = log[(log["feedback"] == 1) & log["compute_s"].notna()]
    if "omega_ref" not in log:
        raise HilError(f"{log_path}: no controller columns (omega_ref ...): not a scenario controller's log")
    names = ["none", *db.names(), FALLBACK]
    t = log["t_s"].astype(float).to_numpy()
    if rock_at_sample is not None:
        true = [rock_at_sample(int(s)) for s in log["sample"]]
    else:
        true = [scenario.rock_at(x - scenario.controller_period) for x in t]   # step ending at the sample
    frame = pd.DataFrame({
        "time": t, "omega_ref": log["omega_ref"].astype(float).to_numpy(),
        "omega_1": log["omega_1"].astype(float).to_numpy(), "T_ref": log["T_ref"].astype(float).to_numpy(),
        "T_command": log["T_command"].astype(float).to_numpy(), "T_el": log["T_el_meas"].astype(float).to_numpy(),
        "T_fric_est": log["T_fric_est"].astype(float).to_numpy(),
        "omega_2_est": log["omega_2_est"].astype(float).to_numpy(),
        "T_12_est": log["T_12_est"].astype(float).to_numpy(),
        "rock_true": pd.Categorical(true, categories=names),
        "rock_identified": pd.Categorical(log["rock_identified"].astype(str).to_numpy(), categories=names),
    })
    for j in range(1, 6):
        frame[f"r_{j}"] = log[f"r_{j}"].astype(float).to_numpy()
    return frame


MIN_RUN_CYCLES = 10    # below this a run has no timing statistics or KPIs worth writing


def check_run_options(rig, *, duration_s, watchdog_cycles, out, force) -> tuple[float, int | None]:
    """Refuse bad run options before anything touches the bus.

    Parameters
    ----------
    rig : hil.rig.RigProfile
        Gives the control period.
    duration_s : float
        Run length [s]: finite, > 0 and at least ``MIN_RUN_CYCLES`` control periods.
    watchdog_cycles : int or None
        Missed feedbacks in a row that stop the run (None: the rig profile's); an integer > 0.
    out : Path
        The run folder; it must not exist with content unless ``force``.
    force : bool
        Replace ``out``.

    Returns
    -------
    (float, int or None)
        The checked duration [s] and watchdog cycles.

    Raises
    ------
    HilError
        Naming the option and the value.
    """
    duration_s = check_number(duration_s, "--duration (duration_s)", HilError, bound="> 0")
    if duration_s < MIN_RUN_CYCLES * rig.period_s - 1e-12:
        raise HilError(f"duration {duration_s:g} s is shorter than {MIN_RUN_CYCLES} control periods of"
                       f" {rig.period_s * 1e3:g} ms (rig {rig.name}); give at least"
                       f" {MIN_RUN_CYCLES * rig.period_s:g} s")
    if watchdog_cycles is not None:
        watchdog_cycles = check_number(watchdog_cycles, "--watchdog-cycles (watchdog cycles)", HilError,
                                       bound="> 0", integer=True)
    if out.exists() and not force and (not out.is_dir() or any(out.iterdir())):
        raise HilError(f"output folder {out} exists and is not empty (use --force to replace it)")
    return duration_s, watchdog_cycles


def hil_run(*, scenario=DEFAULT_SCENARIO, bus="virtual", rig="paper-rig", duration_s=None, out_dir=None,
            rocks=None, plant="auto", controller=None, watchdog_cycles=None, emulate=None, on_ready=None,
            make_plots=True, force=False, predictor=True, on_log=None, monitor=None, realtime=False,
            rt_priority=rt.DEFAULT_PRIORITY, cpu=None, virtual_clock=False) -> dict:
    """One HIL run; returns its summary (``bench.sim.record.RunRecord.summary``, as written to
    ``out_dir/summary.json``).

    ``scenario`` (name, path or Scenario) gives setpoint, controller and, for the emulated drive, the
    rock schedule (``rocks`` overrides it, e.g. "1.5:granite"). ``controller`` overrides
    ``make_controller``; ``emulate`` (default: when the bus is virtual) runs the emulated drive in this
    process; ``on_ready(drive, emulated)`` is called once enabled (tests), ``on_log(path)`` with the live cycle log
    before the run starts. ``out_dir`` is written as a run folder (``bench.sim.runfolder.run_folder``):
    claimed atomically, its status marker ``.drillbench-run.json`` says running while the cycle log grows
    in it, then complete, interrupted (Ctrl-C/SIGTERM) or failed. ``monitor`` (a
    ``hil.liveview.LiveState``) is handed to ``run_loop``: it sees every cycle and can request a stop.

    Signals (``bench.util.signals``): SIGINT / SIGTERM during the bring-up abort it and disable the
    drive; once the drive is enabled the first one is a stop request taken by the loop (at its first
    cycle at the latest), every later one is noted (``setup.signals_received``, the stop report's
    ``signals_noted``) and the stop sequence and the record finish. A signal that arrives while the
    record of a run that ended otherwise is written is raised once it is complete: the run folder keeps
    the run's own outcome and notes the request (``stop_request`` in its marker), and ``RunInterrupted``
    propagates.

    Every option is checked, and the bus opened and the drive enabled, before the run folder is made:
    a refused start (bad option, no bus, no drive, drive not ready) raises a ``DrillbenchError`` and
    leaves no folder. Once the loop runs, every stop (safety trip, drive fault, overspeed, watchdog,
    bus error, Ctrl-C, exception) ends with the stop report in the summary, ``results.parquet`` of
    every cycle the controller ran, and the plots. ``realtime`` runs the loop under ``hil.rt.loop_context``
    (SCHED_FIFO at ``rt_priority``, locked memory, no garbage collection); ``cpu`` pins it to that CPU.
    ``virtual_clock`` (in-process emulated drive only) runs the loop on ``hil.clock.FreeRunningClock``:
    the cycles back to back, as fast as the host computes the master and the drive, with the plant,
    samples, frames and files of a run on the rig's period; the timing it records is not the rig's.
    """
    rig_profile = load_rig(rig)            # missing profile -> DatabaseError before touching the bus
    scenario = load_scenario(scenario) if isinstance(scenario, (str, Path)) else scenario
    db = load_database()
    bus_cfg = load_bus_config(bus)
    emulate = bus_cfg["interface"] == "virtual" if emulate is None else emulate
    duration_s = scenario.duration if duration_s is None else duration_s
    out = Path(out_dir) if out_dir else default_run_dir(f"hil-{scenario.name}", "hil-runs")
    duration_s, watchdog_cycles = check_run_options(rig_profile, duration_s=duration_s,
                                                    watchdog_cycles=watchdog_cycles, out=out, force=force)
    rt.check_options(rt_priority, cpu)
    if virtual_clock and not emulate:
        raise HilError("the virtual clock is for the in-process emulated drive only (--bus virtual): a drive on"
                       " another bus runs on its own time")
    if virtual_clock and realtime:
        raise HilError("--virtual-clock and --realtime exclude each other: the virtual clock has no deadline to"
                       " keep")
    if virtual_clock and drive_class(rig_profile.protocol).clocks_loop:
        raise HilError(f"rig {rig_profile.name}: its {rig_profile.protocol} drive starts each cycle with its own"
                       " sample, so it cannot run on the virtual clock")
    if rocks and not emulate:
        raise HilError("--rocks sets the emulated drive's rock contact; the drive on this bus is external"
                       " (its rocks are whatever the rig drills)")
    ctrl = as_loop_controller(controller or make_controller(scenario, rig_profile, db, predictor=predictor))
    if duration_s < scenario.duration:   # a shortened run: the layers it does not reach are not part of it
        scenario = scenario.replace(duration=duration_s,
                                    formation=tuple(la for la in scenario.formation if la.start < duration_s))
    schedule = None
    if emulate:
        from .emulated_drive import parse_rock_schedule, schedule_from_scenario
        schedule = parse_rock_schedule(rocks) if rocks else schedule_from_scenario(scenario, rig_profile, db)
    with signals.stop_signals(), contextlib.ExitStack() as cleanup:
        # real-time mode from before the bus opens: locking the memory of a big process and the last
        # collection take seconds (heartbeats would be lost mid-run), and the CAN threads started
        # from here on inherit the scheduling policy and the CPU
        rt_report = cleanup.enter_context(rt.loop_context(realtime, priority=rt_priority, cpu=cpu))
        emulated = None
        if emulate:
            from bench.model.rocks import NO_CONTACT

            from .drive import emulator_class
            from .emulator_plant import make_plant, scenario_plant

            # a scenario's plant FMU from elsewhere is what the emulated drive runs (its [plant_fmu])
            emulator_plant = (scenario_plant(scenario, rig_profile) if scenario.plant_fmu is not None
                              else make_plant(rig_profile.plant, NO_CONTACT, plant))
            emulated = emulator_class(rig_profile.protocol)(open_bus(bus_cfg), rig_profile, plant=emulator_plant,
                                                            rock_schedule=schedule).start()
            cleanup.callback(emulated.close)
        drive = open_drive(open_bus(bus_cfg), rig_profile)
        cleanup.callback(drive.close)
        if not realtime:
            # as the real-time mode does on entry and the campaign before each enable: a full collection
            # that the bring-up's allocations start just after the enable would hold the GIL, and stop
            # the loop (and an in-process emulated drive), for tens of ms
            rt.settle_heap()
            cleanup.callback(gc.unfreeze)
        t = time.monotonic()
        try:
            drive.enable()
            enable_s = time.monotonic() - t
            if on_ready is not None:
                on_ready(drive, emulated)
            safety = Safety(drive, rig_profile, watchdog_cycles)
            safety.check_ready()
        except BaseException:
            with signals.shielded():
                drive.disable()        # a half-done bring-up leaves no power stage on (never raises)
            raise
        # from here on a signal is a stop request that the loop takes at its first cycle: the drive is
        # enabled, and only the loop's stop sequence (quick stop, standstill, disable) may end that
        try:
            with signals.polled(), run_folder(out, force=force) as tmp:
                log_path = tmp / "cycles.csv"
                if on_log is not None:
                    on_log(log_path)
                if monitor is not None:
                    from .liveview.state import run_meta
                    monitor.meta = run_meta(scenario, source="hil", rig=rig_profile, schedule=schedule,
                                            vectors=ctrl.stack.vectors if ctrl.stack is not None else None)
                result = run_loop(drive, ctrl, safety, period_s=rig_profile.period_s, duration_s=duration_s,
                                  log_path=log_path, monitor=monitor,
                                  clock=FreeRunningClock() if virtual_clock else None)
                with signals.shielded():   # the record is written whole, whatever arrives meanwhile
                    cleanup.close()        # drive and emulator off the bus, normal mode, before the post-processing
                    record = _run_record(result, ctrl, scenario, db, rig_profile, emulated, schedule, log_path,
                                         setup={"mode": "hil", "rig": rig_profile.name, "bus": bus_cfg,
                                                "period_s": rig_profile.period_s, "duration_s": duration_s,
                                                "emulated_drive": bool(emulate), "enable_s": enable_s,
                                                "final": safety.report,
                                                "torque_commands_clamped": safety.limiter.clamped,
                                                "log": str(out / "cycles.csv"),
                                                "delay_predictor": ctrl.delay_predictor, "realtime": rt_report,
                                                "clock": "free-running virtual" if virtual_clock else "wall",
                                                "signals_received": signals.received()})
                    record.write(tmp, db=db, make_plots=make_plots)
                signals.check()            # a signal during the record: the run folder says interrupted
        except BaseException:
            if safety.report is None:      # the loop never ran its stop sequence (e.g. no run folder)
                with signals.shielded():
                    drive.disable()
            raise
    return json.loads((out / "summary.json").read_text())


def _run_record(result, ctrl, scenario, db, rig_profile, emulated, schedule, log_path, setup) -> RunRecord:
    """The run record of a finished loop: results of the cycles the controller ran, the stop's cause."""
    frame = None
    stack = ctrl.stack
    if stack is not None:
        frame = results_frame(log_path, scenario, db, emulated.rock_at_sample if emulated else None)
        if len(frame):    # a stopped or interrupted run: KPIs and plots only for the layers it reached
            end = float(frame["time"].iloc[-1])
            scenario = scenario.replace(formation=tuple(la for la in scenario.formation if la.start < end))
    stop = result.stop
    status = "interrupted" if result.interrupted else "stopped" if stop else "ok"
    setup = dict(setup, emulator_plant=type(emulated.plant).__name__ if emulated else "external",
                 emulator_stalls=emulated.stalls.as_dict() if emulated else "external drive",
                 rock_schedule=[[t_s, r.name] for t_s, r in schedule] if schedule else "external drive",
                 stop=stop, interrupted=result.interrupted)
    return RunRecord(
        scenario=scenario, frame=frame, observed_layers=True, status=status,
        error=f"{stop['reason']}: {stop['detail']}" if stop else None,
        plant=stack.plant if stack is not None else rig_profile.plant,
        vectors=stack.vectors if stack is not None else {},
        designs=stack.designs if stack is not None else {},
        timing=result.timing(), setup=setup)
