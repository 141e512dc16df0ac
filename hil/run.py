"""``drillbench hil [SCENARIO] [--bus CONFIG] [--duration S] [--json]``: a HIL run over CAN.

Default: the emulated CiA 402 rig drive in this process on the virtual bus, so it runs anywhere.
With ``--bus loopback`` / ``--bus can0`` (or a TOML file) the drive is whatever answers on that bus
(``drillbench emulate-drive`` or a real drive). The controller comes from ``make_controller`` -- the
seam where the scenario's state controller, observer and adaptive algorithm plug in.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.errors import ScenarioError

from .bus import load_bus_config, open_bus
from .cia402 import CiA402Drive
from .errors import HilError
from .realtime import run_loop
from .rig import load_rig
from .safety import Safety

SCENARIOS = ("speed-step",)


class SpeedPI:
    """Speed PI on omega_1: T = K_p e + K_i integral(e), e = omega_ref(t) - omega_1.

    omega_ref steps from 0 to ``setpoint_rad_s`` at ``step_at_s``. The integral stops while the
    output is saturated at ``limit_Nm`` (anti-windup), so the rig limit does not cause overshoot.
    """

    log_columns = ("omega_ref", "integral")

    def __init__(self, K_p: float, K_i: float, setpoint_rad_s: float, step_at_s: float, limit_Nm: float,
                 period_s: float):
        self.K_p, self.K_i = K_p, K_i
        self.setpoint_rad_s, self.step_at_s = setpoint_rad_s, step_at_s
        self.limit_Nm, self.period_s = limit_Nm, period_s
        self.integral = 0.0
        self.omega_ref_now = 0.0

    def omega_ref(self, t: float) -> float:
        return self.setpoint_rad_s if t >= self.step_at_s else 0.0

    def __call__(self, t: float, feedback) -> float:
        self.omega_ref_now = self.omega_ref(t)
        error = self.omega_ref_now - feedback.omega_1
        unsaturated = self.K_p * error + self.K_i * (self.integral + error * self.period_s)
        if abs(unsaturated) < self.limit_Nm:
            self.integral += error * self.period_s
        return self.K_p * error + self.K_i * self.integral

    def log_values(self):
        return (self.omega_ref_now, self.integral)


def make_controller(scenario: str, rig, *, setpoint_rad_s: float = 30.0, step_at_s: float = 0.5,
                    bandwidth_rad_s: float = 20.0):
    """The controller for ``scenario`` on ``rig``: ``controller(t, feedback) -> torque [Nm]``.

    For now a speed PI tuned on the rig's rigid-body inertia: K_p = J omega_c, K_i = K_p omega_c / 4
    (crossover omega_c, PI zero a quarter below it); the scenario's PI state controller, observer
    and adaptive algorithm replace it here.
    """
    if scenario not in SCENARIOS:
        raise ScenarioError(f"HIL scenario {scenario!r} is unknown (known: {', '.join(SCENARIOS)})")
    J = rig.plant.J_M + rig.plant.J_L
    K_p = J * bandwidth_rad_s
    return SpeedPI(K_p=K_p, K_i=K_p * bandwidth_rad_s / 4.0, setpoint_rad_s=setpoint_rad_s, step_at_s=step_at_s,
                   limit_Nm=rig.max_torque_Nm, period_s=rig.period_s)


def _write_json_atomic(path: Path, doc: dict):
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as fh:
        json.dump(doc, fh, indent=2, default=float)
        fh.write("\n")
    os.replace(tmp, path)


def tracking_kpis(log_path: Path, settle_after_s: float) -> dict:
    """Mean and max |omega_ref - omega_1| [rad/s] over the cycles after ``settle_after_s``."""
    import pandas as pd

    df = pd.read_csv(log_path)
    df = df[(df["feedback"] == 1) & (pd.to_numeric(df["t_s"], errors="coerce") >= settle_after_s)]
    if df.empty or "omega_ref" not in df:
        return {}
    err = (df["omega_ref"] - df["omega_1"]).abs()
    return {"mean_abs_speed_error_rad_s": float(err.mean()), "max_abs_speed_error_rad_s": float(err.max()),
            "from_t_s": settle_after_s}


def hil_run(*, scenario="speed-step", bus="virtual", rig="paper-rig", duration_s=3.0, out_dir=None,
            rocks="0:none", plant="auto", controller=None, watchdog_cycles=None, emulate=None,
            setpoint_rad_s=30.0, step_at_s=0.5, on_ready=None) -> dict:
    """One HIL run; returns the summary dict (also written to ``out_dir/summary.json``).

    ``controller`` overrides ``make_controller``; ``emulate`` (default: when the bus is virtual) runs
    the emulated drive in this process; ``on_ready(drive, emulated)`` is called once enabled (tests).
    """
    rig_profile = load_rig(rig)            # missing profile -> DatabaseError before touching the bus
    bus_cfg = load_bus_config(bus)
    emulate = bus_cfg["interface"] == "virtual" if emulate is None else emulate
    ctrl = controller or make_controller(scenario, rig_profile, setpoint_rad_s=setpoint_rad_s, step_at_s=step_at_s)
    out_dir = Path(out_dir or f"hil-runs/{time.strftime('%Y%m%d-%H%M%S')}")
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "cycles.csv"
    if log_path.exists():
        raise HilError(f"{log_path} exists; choose another --out directory")
    emulated = None
    if emulate:
        from .emulated_drive import EmulatedDrive, parse_rock_schedule
        from .plant import make_plant
        from bench.rocks import NO_CONTACT

        emulated = EmulatedDrive(open_bus(bus_cfg), rig_profile, plant=make_plant(rig_profile.plant, NO_CONTACT, plant),
                                 rock_schedule=parse_rock_schedule(rocks)).start()
    try:
        drive = CiA402Drive(open_bus(bus_cfg), rig_profile)
        try:
            t = time.monotonic()
            drive.enable()
            enable_s = time.monotonic() - t
            if on_ready is not None:
                on_ready(drive, emulated)
            safety = Safety(drive, rig_profile, watchdog_cycles)
            result = run_loop(drive, ctrl, safety, period_s=rig_profile.period_s, duration_s=duration_s,
                              log_path=log_path)
        finally:
            drive.close()
    finally:
        if emulated is not None:
            emulated.close()
    summary = {
        "scenario": scenario, "rig": rig_profile.name, "bus": bus_cfg, "period_s": rig_profile.period_s,
        "duration_s": duration_s, "emulated_drive": bool(emulate), "plant": type(emulated.plant).__name__
        if emulated else "external", "enable_s": enable_s, "stop": result.stop, "final": safety.report, "interrupted": result.interrupted,
        "timing": result.timing(), "torque_commands_clamped": safety.limiter.clamped,
        "kpis": tracking_kpis(log_path, step_at_s + 1.0) if hasattr(ctrl, "omega_ref") else {},
        "log": str(log_path),
    }
    _write_json_atomic(out_dir / "summary.json", summary)
    return summary


def format_timing(summary: dict) -> str:
    tm = summary["timing"]
    lines = [f"HIL run: {summary['scenario']} on {summary['rig']}, {tm['cycles']} cycles of"
             f" {summary['period_s'] * 1e3:g} ms, stop: {summary['stop']['reason'] if summary['stop'] else '-'}"]
    lines.append(f"  {'':22s} {'p50':>9s} {'p99':>9s} {'max':>9s}   [ms]")
    for key, label in (("sync_lateness_s", "SYNC lateness"), ("period_error_s", "|period error|"),
                       ("compute_s", "controller compute"), ("feedback_latency_s", "feedback latency")):
        p = tm[key]
        lines.append(f"  {label:22s} " + " ".join(f"{p[q] * 1e3:9.3f}" if math.isfinite(p[q]) else f"{'-':>9s}"
                                                  for q in ("p50", "p99", "max")))
    lines.append(f"  missed feedback: {tm['missed_feedback']}, skipped cycles: {tm['skipped_cycles']},"
                 f" clamped commands: {summary['torque_commands_clamped']}")
    for k, v in summary.get("kpis", {}).items():
        lines.append(f"  {k}: {v:.4g}")
    lines.append(f"  log: {summary['log']}")
    return "\n".join(lines)


def configure_parser(parser):
    parser.add_argument("scenario", nargs="?", default="speed-step", help=f"scenario ({', '.join(SCENARIOS)})")
    parser.add_argument("--bus", default="virtual",
                        help="bus config: TOML path or built-in virtual, loopback, can0, vcan0 (default virtual:"
                             " emulated drive in this process)")
    parser.add_argument("--rig", default="paper-rig", help="rig profile in data/rigs/ (default paper-rig)")
    parser.add_argument("--duration", type=float, default=3.0, help="run length in s (default 3)")
    parser.add_argument("--setpoint", type=float, default=30.0, help="speed setpoint [rad/s] (default 30)")
    parser.add_argument("--rocks", default="0:none",
                        help="emulated drive only: rock contact over time, e.g. '1.5:granite,3:sandstone'")
    parser.add_argument("--plant", choices=("auto", "fmu", "rigid"), default="auto",
                        help="emulated drive only: plant model (auto: DrillString FMU when available)")
    parser.add_argument("--watchdog-cycles", type=int, default=None, help="override the rig profile's watchdog")
    parser.add_argument("--out", default=None, help="output directory (default hil-runs/TIMESTAMP)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args) -> int:
    # SIGTERM ends the run like Ctrl-C: quick stop, disable, logs closed
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    summary = hil_run(scenario=args.scenario, bus=args.bus, rig=args.rig, duration_s=args.duration,
                      out_dir=args.out, rocks=args.rocks, plant=args.plant, watchdog_cycles=args.watchdog_cycles,
                      setpoint_rad_s=args.setpoint)
    print(json.dumps(summary, indent=2, default=float) if args.json else format_timing(summary))
    if summary["interrupted"]:
        return 130
    stop = summary["stop"]
    if stop and stop["reason"] not in ("end of run",):
        print(f"drillbench hil: stopped by safety: {stop['reason']}: {stop['detail']}", file=sys.stderr)
        return 1
    return 0
