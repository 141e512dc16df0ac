"""The limits of surface-only control in the negative-slope region (drillbench issue 14), measured.

    python tools/surface_limit_map.py [--out docs/img] [--force] [--quick] [--encoder | --telemetry]

Writes (atomically; existing files only with --force):
  OUT/surface_limit_map.png   heat maps: bit-speed severity over encoder noise and operating speed (sandstone,
                              lightly damped string) for surface-state, SoftTorque and Z-Torque, and the
                              observability floor of the bit speed (white-speed-noise sensor model)
  OUT/surface_limit_map.md    the same numbers as markdown tables (printed too)
With --encoder instead (the quantised-angle encoder of bench.sim.sensors, its resolution per row):
  OUT/surface_encoder_map.png heat map: surface-state severity over encoder counts per revolution and
                              operating speed, and the floor with the angle measured
  OUT/surface_encoder_map.md  the same numbers, with SoftTorque and Z-Torque at the rig's 1 mrad encoder
With --telemetry instead (the downhole-state controller on a downhole sub's bit speed over telemetry,
bench.sim.telemetry; the shipped negative-slope scenario, whose two windows are two friction slopes):
  OUT/telemetry_latency_map.png heat maps: severity over sample period x delay, one per window
  OUT/telemetry_latency_map.md  the same numbers, with surface-state alone as the reference row

Cases (``case_scenario``): the negative-slope scenario's string and engagement (setpoint ramp to the speed
over 4 s from 1 s, sandstone engaged at 8 s over 5 s), one speed per run, 30 s; current noise 0.5 Nm with
every non-zero encoder noise, seed 1. Severity and stuck fraction over the second half of the contact
(19-30 s), as the negative-slope tests. The floor is ``bench.control.surface_state.bit_speed_floor`` (linear,
Kalman, no process noise) at the rock's slope at that speed.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench.control.surface_state import _filter_gain, _model_matrices, bit_speed_floor, lqr_vector, surface_loop_std  # noqa: E402
from bench.model.plants import load_plant  # noqa: E402
from bench.model.rocks import load_database  # noqa: E402
from bench.sim.kpi import severity  # noqa: E402
from bench.sim.master import run  # noqa: E402
from bench.sim.scenario import Layer, NoiseSettings, SetpointChange, load_scenario  # noqa: E402
from bench.sim.sensors import QUANTISED_ANGLE, SensorSettings  # noqa: E402
from bench.util.atomic import write_text  # noqa: E402
from bench.util.figures import pyplot, save_figure  # noqa: E402

CONTROLLERS = (("surface-state", "surface-state"), ("SoftTorque", "soft-torque"), ("Z-Torque", "z-torque"))
SPEEDS = (0.8, 1.0, 1.15, 1.3, 1.6, 2.0)  # rad/s
NOISES = (0.0, 0.001, 0.003, 0.01)  # rad/s encoder noise per sample
FLOOR_NOISES = (0.001, 0.002, 0.005, 0.01, 0.02)
CONTACT_START, DURATION = 8.0, 30.0
# encoder counts per revolution of the --encoder map: 1024 and 4096 lines' worth, the rig's CiA 402 position
# unit (1 mrad), 65536 (bench.ingest.rigsim's encoder), 2^20
COUNTS = (1024.0, 4096.0, 2 * math.pi / 1e-3, 65536.0, 2.0 ** 20)
RIG_COUNTS = 2 * math.pi / 1e-3


def case_scenario(speed: float, omega_noise_std: float, kind: str, rock: str = "sandstone", seed: int = 1,
                  counts_per_rev: float | None = None):
    """The negative-slope string and engagement at one speed [rad/s] and white encoder-speed noise [rad/s]
    (the white-speed-noise sensor model), or with ``counts_per_rev`` the quantised-angle encoder of that
    resolution (speed extrapolated as in the shipped scenario; torque noise 0.5 Nm then too)."""
    base = load_scenario("negative-slope").with_controller(kind=kind)
    if counts_per_rev is None:
        sensors = SensorSettings()
        noise = NoiseSettings(omega_noise_std, 0.5 if omega_noise_std > 0 else 0.0, seed)
    else:
        sensors = replace(base.sensors, encoder=QUANTISED_ANGLE, counts_per_rev=counts_per_rev)
        noise = NoiseSettings(0.0, 0.5, seed)
    return replace(base, duration=DURATION, setpoint=(SetpointChange(time=1.0, value=speed, ramp=4.0),),
                   formation=(Layer(start=CONTACT_START, rock=rock, ramp=5.0),), noise=noise, sensors=sensors)


def second_half(scenario):
    """Result of one run: severity and stuck fraction of the second half of the contact, rock at the end."""
    try:
        frame = run(scenario, progress=False).frame
    except Exception as exc:  # a diverged run is a result of the map, not an error of the tool
        return {"severity": math.inf, "stuck": 1.0, "rock": "-", "error": str(exc).split(":")[0]}
    mask = frame.time.to_numpy() > (CONTACT_START + scenario.duration) / 2
    omega_2 = frame.omega_2.to_numpy()[mask]
    return {"severity": severity(omega_2), "omega_2_sd": float(np.std(omega_2)), "omega_2_mean": float(np.mean(omega_2)),
            "stuck": float(np.mean(frame.stuck.to_numpy()[mask] > 0.5)),
            "T_ref_sd": float(np.std(frame.T_ref.to_numpy()[mask])),
            "rock": str(frame.rock_identified.to_numpy()[-1])}


def pareto(plant, slope: float, omega_noise_std: float, Ts: float, torque_weights,
           offset_stds=(1e-3, 0.01, 0.03, 0.1, 0.3)) -> list:
    """(torque weight, omega_2 sd, T_ref sd) of the linear loop (``surface_loop_std``, the controller's law)
    with the LQR vector of each torque weight and, of the friction-offset filters ``offset_stds`` (level and
    rate alike), the one giving the smallest omega_2 sd: the best this structure does at that weight."""
    A_d, _, g_d = _model_matrices(plant, Ts)
    rows = []
    for tw in torque_weights:
        r = lqr_vector(plant, slope, Ts, {"torque_weight": tw})
        best = (math.inf, math.inf)
        for q in offset_stds:
            gain, _ = _filter_gain(A_d, g_d, slope, omega_noise_std, Ts, q, q)
            try:
                sd = surface_loop_std(plant, r, Ts, gain, slope, slope, omega_noise_std)
            except Exception:
                continue
            best = min(best, (sd["omega_2"], sd["T_ref"]))
        rows.append((tw, *best))
    return rows


def parse_args(argv) -> dict:
    """{"out": Path, "force": bool, "quick": bool, "encoder": bool, "telemetry": bool} from the command line
    (the options of the usage line above; a tool, not a ``drillbench`` command, so no argument parser)."""
    args = {"out": ROOT / "docs" / "img", "force": False, "quick": False, "encoder": False, "telemetry": False}
    argv = list(argv)
    while argv:
        arg = argv.pop(0)
        if arg in ("--force", "--quick", "--encoder", "--telemetry"):
            args[arg[2:]] = True
        elif arg == "--out" and argv:
            args["out"] = Path(argv.pop(0))
        elif arg.startswith("--out="):
            args["out"] = Path(arg.split("=", 1)[1])
        else:
            raise SystemExit(f"surface_limit_map: unknown argument {arg!r}\n{__doc__.splitlines()[2].strip()}")
    if args["encoder"] and args["telemetry"]:
        raise SystemExit("surface_limit_map: --encoder and --telemetry are two maps; ask for one")
    return args


# --telemetry: downhole sample period [s] (wired pipe's 20 Hz, a slow link, mud pulse's 8 s frame) x delay [s]
# (wired pipe's 30 ms, ten times that, mud-pulse-like 3 s, mud pulse's 10 s)
TELEMETRY_PERIODS = (0.05, 1.0, 8.0)
TELEMETRY_DELAYS = (0.03, 0.3, 3.0, 10.0)
# the shipped negative-slope scenario's two windows [s]: sandstone at 1.0 rad/s, then at 1.3 rad/s
TELEMETRY_WINDOWS = ((8.0, 30.0), (30.0, 50.0))


def telemetry_scenario(period: float | None, delay: float | None, seed: int = 1):
    """The shipped negative-slope scenario (its 1 mrad encoder) under ``downhole-state`` with a downhole
    sample every ``period`` [s], ``delay`` [s] late (both None: ``surface-state`` alone); torque noise 0.5 Nm,
    noise seed ``seed``, as the shipped-scenario protocol of docs/sensors.md."""
    base = load_scenario("negative-slope")
    if period is None:
        scenario = base.with_controller(kind="surface-state")
    else:
        scenario = base.with_controller(kind="downhole-state", link="wired-pipe", telemetry_period=period,
                                        telemetry_delay=delay)
    return replace(scenario, noise=NoiseSettings(0.0, 0.5, seed))


def window_results(scenario, windows=TELEMETRY_WINDOWS) -> list:
    """[{severity, stuck, rock}] of the second half of each window of one run (severity inf: the run failed)."""
    try:
        frame = run(scenario, progress=False).frame
    except Exception as exc:  # a diverged run is a result of the map, not an error of the tool
        return [{"severity": math.inf, "stuck": 1.0, "rock": "-", "error": str(exc).split(":")[0]} for _ in windows]
    t = frame.time.to_numpy()
    out = []
    for start, end in windows:
        mask = (t > (start + end) / 2) & (t < end)
        out.append({"severity": severity(frame.omega_2.to_numpy()[mask]),
                    "stuck": float(np.mean(frame.stuck.to_numpy()[mask] > 0.5)),
                    "rock": str(frame.rock_identified.to_numpy()[mask][-1])})
    return out


def telemetry_grid(periods, delays, seed: int = 1) -> dict:
    """{(period, delay): window_results} of the downhole-state controller over the grid, and
    {(None, None): ...} for surface-state alone."""
    results = {(None, None): window_results(telemetry_scenario(None, None, seed))}
    for period in periods:
        for delay in delays:
            results[period, delay] = window_results(telemetry_scenario(period, delay, seed))
            print(f"period {period:<5g} delay {delay:<5g} {results[period, delay]}", file=sys.stderr, flush=True)
    return results


def telemetry_table(results: dict, periods, delays) -> str:
    """The markdown table of ``telemetry_grid``'s results: rows sample period, columns delay, cells the
    severity of the 1.0 / 1.3 rad/s windows (``stuck x`` where the bit stuck a fraction x; ``div.`` for a run
    that failed); the row of surface-state alone below."""
    def cell(res):
        parts = []
        for r in res:
            if not math.isfinite(r["severity"]):
                parts.append("div.")
            else:
                parts.append(f"{r['severity']:.2g}" + (f" (stuck {r['stuck']:.2f})" if r["stuck"] > 0 else ""))
        return " / ".join(parts)

    lines = ["| period \\ delay | " + " | ".join(f"{d:g} s" for d in delays) + " |",
             "|---|" + "---|" * len(delays)]
    for period in periods:
        lines.append(f"| {period:g} s | " + " | ".join(cell(results[period, d]) for d in delays) + " |")
    lines.append(f"| surface-state alone | {cell(results[None, None])} |" + " |" * (len(delays) - 1))
    return "\n".join(lines) + "\n"


def output_targets(args, stem: str) -> tuple:
    """(STEM.md, STEM.png) in the output folder, refused before the runs if either exists without --force."""
    targets = (args["out"] / f"{stem}.md", args["out"] / f"{stem}.png")
    for path in targets:
        if path.exists() and not args["force"]:
            raise SystemExit(f"{path} exists (use --force to replace it)")
    return targets


def telemetry_map(args) -> int:
    """The --telemetry map: downhole-state over telemetry sample period x delay on negative-slope."""
    targets = output_targets(args, "telemetry_latency_map")
    periods, delays = ((0.05, 8.0), (0.03, 10.0)) if args["quick"] else (TELEMETRY_PERIODS, TELEMETRY_DELAYS)
    results = telemetry_grid(periods, delays)
    text = ("Severity of omega_2 in the second half of the 1.0 / 1.3 rad/s windows of negative-slope (sandstone, "
            "slope -7.2 / -3.8 Nm s/rad), downhole-state on the downhole sub's bit speed (resolution 0.01 rad/s), "
            "the rig's 1 mrad encoder, torque noise 0.5 Nm, seed 1; rows: telemetry sample period, columns: "
            "delay\n\n" + telemetry_table(results, periods, delays))
    print(text)

    def write_png(path):
        plt = pyplot()
        fig, axes = plt.subplots(1, len(TELEMETRY_WINDOWS), figsize=(9, 3.8), constrained_layout=True)
        reference = results[None, None]
        for w, ax in enumerate(axes):
            grid = np.array([[results[p, d][w]["severity"] for d in delays] for p in periods])
            im = ax.imshow(np.minimum(np.nan_to_num(grid, nan=1.0, posinf=1.0), 0.2), origin="lower", aspect="auto",
                           cmap="RdYlGn_r", vmin=0.0, vmax=0.2)
            for i in range(grid.shape[0]):
                for j in range(grid.shape[1]):
                    g = grid[i, j]
                    ax.text(j, i, "div." if not math.isfinite(g) else (">1" if g > 1 else f"{g:.3f}"), ha="center",
                            va="center", fontsize=8)
            ax.set_xticks(range(len(delays)), [f"{d:g}" for d in delays], fontsize=8)
            ax.set_yticks(range(len(periods)), [f"{p:g}" for p in periods], fontsize=8)
            start, end = TELEMETRY_WINDOWS[w]
            ax.set_title(f"downhole-state, window {start:g}-{end:g} s\n(surface-state alone: "
                         f"{reference[w]['severity']:.3f})", fontsize=9)
            ax.set_xlabel("telemetry delay [s]", fontsize=8)
            ax.set_ylabel("sample period [s]", fontsize=8)
        fig.colorbar(im, ax=axes, shrink=0.8, label="severity (colour clipped at 0.2)")
        save_figure(fig, path, dpi=100, force=args["force"])

    write_text(targets[0], "# Telemetry latency map (tools/surface_limit_map.py --telemetry)\n\n" + text,
               force=args["force"])
    write_png(targets[1])
    return 0


def encoder_map(args) -> int:
    """The --encoder map: surface-state over counts per revolution x speed, the floor with the angle measured."""
    targets = output_targets(args, "surface_encoder_map")
    speeds, counts = ((1.0, 1.3), (RIG_COUNTS, 65536.0)) if args["quick"] else (SPEEDS, COUNTS)
    plant, db = load_plant("lightly-damped"), load_database()
    sandstone = db.scaled("sandstone")
    Ts = load_scenario("negative-slope").controller_period
    lines = []
    out = lines.append
    header = "| counts/rev (q [mrad]) | " + " | ".join(
        f"{v:g} ({float(sandstone.friction_slope(v)):+.1f})" for v in speeds) + " |"
    out("## Floor with the angle measured: lower bound on the bit-speed sd [rad/s] under quantisation noise "
        "q / sqrt(12) (white), no process noise\n")
    out(header)
    out("|---|" + "---|" * len(speeds))
    floor = np.zeros((len(counts), len(speeds)))
    for i, c in enumerate(counts):
        q = 2 * math.pi / c
        for j, v in enumerate(speeds):
            floor[i, j] = bit_speed_floor(plant, float(sandstone.friction_slope(v)), q / math.sqrt(12), Ts, "phi_1")
        out(f"| {c:.0f} ({q * 1e3:.3g}) | " + " | ".join(f"{floor[i, j]:.5f}" for j in range(len(speeds))) + " |")
    results = {}
    for c in counts:
        for v in speeds:
            results["surface-state", c, v] = second_half(case_scenario(v, 0.0, "surface-state", counts_per_rev=c))
            print(f"surface-state counts {c:<9.0f} speed {v:<5g} {results['surface-state', c, v]}", file=sys.stderr,
                  flush=True)
    for label, kind in CONTROLLERS[1:]:
        for v in speeds:
            results[label, RIG_COUNTS, v] = second_half(case_scenario(v, 0.0, kind, counts_per_rev=RIG_COUNTS))
    out("\n## Measured: severity of omega_2 / stuck fraction / T_ref sd [Nm], second half of the contact "
        "(sandstone, lightly damped, torque noise 0.5 Nm, seed 1; columns: speed [rad/s] (slope [Nm s/rad]))\n")

    def cell(res, rock=False):
        sev = res["severity"]
        text = (f"{sev:.3f} / {res['stuck']:.2f}" if math.isfinite(sev)
                else f"{'diverged' if 'error' in res else 'stuck'} / {res['stuck']:.2f}")
        if "T_ref_sd" in res:
            text += f" / {res['T_ref_sd']:.1f}"
        return text + (f" {res['rock']}" if rock else "")

    out("\n**surface-state** (observer on the angle)\n")
    out(header)
    out("|---|" + "---|" * len(speeds))
    for c in counts:
        out(f"| {c:.0f} ({2e3 * math.pi / c:.3g}) | " + " | ".join(cell(results["surface-state", c, v], True)
                                                          for v in speeds) + " |")
    for label, _ in CONTROLLERS[1:]:
        out(f"\n**{label}** (rig encoder, 1 mrad)\n")
        out(header)
        out("|---|" + "---|" * len(speeds))
        out(f"| {RIG_COUNTS:.0f} (1) | " + " | ".join(cell(results[label, RIG_COUNTS, v]) for v in speeds) + " |")
    text = "\n".join(lines) + "\n"
    print(text)

    def write_png(path):
        plt = pyplot()
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.4), constrained_layout=True)
        ticks = [f"{v:g}\n{float(sandstone.friction_slope(v)):+.1f}" for v in speeds]
        grids = (np.array([[results["surface-state", c, v]["severity"] for v in speeds] for c in counts]),
                 2.4 * floor / np.array(speeds))
        titles = ("surface-state: severity, 2nd half of contact", "floor with the angle: 2.4 x sd / speed")
        for ax, grid, title in zip(axes, grids, titles):
            im = ax.imshow(np.minimum(np.nan_to_num(grid, nan=1.0, posinf=1.0), 0.2), origin="lower", aspect="auto",
                           cmap="RdYlGn_r", vmin=0.0, vmax=0.2)
            for i in range(grid.shape[0]):
                for j in range(grid.shape[1]):
                    g = grid[i, j]
                    ax.text(j, i, "div." if not math.isfinite(g) else (">1" if g > 1 else f"{g:.3f}"), ha="center",
                            va="center", fontsize=7)
            ax.set_xticks(range(len(speeds)), ticks, fontsize=8)
            ax.set_yticks(range(len(counts)), [f"{c:.0f}" for c in counts], fontsize=8)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("speed [rad/s] / sandstone slope [Nm s/rad]", fontsize=8)
            ax.set_ylabel("encoder counts per revolution", fontsize=8)
        fig.colorbar(im, ax=axes, shrink=0.8, label="severity (colour clipped at 0.2)")
        save_figure(fig, path, dpi=100, force=args["force"])

    write_text(targets[0], "# Surface-only map over encoder resolution (tools/surface_limit_map.py --encoder)\n\n"
               + text, force=args["force"])
    write_png(targets[1])
    return 0


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if args["encoder"]:
        return encoder_map(args)
    if args["telemetry"]:
        return telemetry_map(args)
    targets = output_targets(args, "surface_limit_map")
    speeds, noises = ((1.0, 1.3), (0.0, 0.01)) if args["quick"] else (SPEEDS, NOISES)
    plant, db = load_plant("lightly-damped"), load_database()
    sandstone = db.scaled("sandstone")
    Ts = load_scenario("negative-slope").controller_period
    lines = []
    out = lines.append

    out("## Operating slope of sandstone (scale 500) at the map's speeds\n")
    out("| speed [rad/s] | " + " | ".join(f"{v:g}" for v in speeds) + " |")
    out("|---|" + "---|" * len(speeds))
    out("| slope [Nm s/rad] | " + " | ".join(f"{float(sandstone.friction_slope(v)):+.2f}" for v in speeds) + " |")

    out("\n## Observability floor: lower bound on the bit-speed sd [rad/s] (relative: / speed)\n")
    out("| encoder noise [rad/s] | " + " | ".join(f"{v:g} rad/s" for v in speeds) + " |")
    out("|---|" + "---|" * len(speeds))
    floor = np.zeros((len(FLOOR_NOISES), len(speeds)))
    for i, wn in enumerate(FLOOR_NOISES):
        for j, v in enumerate(speeds):
            floor[i, j] = bit_speed_floor(plant, float(sandstone.friction_slope(v)), wn, Ts)
        out(f"| {wn:g} | " + " | ".join(f"{floor[i, j]:.4f} ({floor[i, j] / v:.3f})" for j, v in enumerate(speeds))
            + " |")

    out("\n## Best linear trade-off at 0.01 rad/s (LQR over torque weights, best offset filter): "
        "omega_2 sd [rad/s] / T_ref sd\n")
    out("| torque weight | " + " | ".join(f"{v:g} rad/s" for v in speeds) + " |")
    out("|---|" + "---|" * len(speeds))
    weights = (1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2)
    fronts = [pareto(plant, float(sandstone.friction_slope(v)), 0.01, Ts, weights) for v in speeds]
    for k, tw in enumerate(weights):
        out(f"| {tw:g} | " + " | ".join(f"{f[k][1]:.4f} / {f[k][2]:.1f} Nm" for f in fronts) + " |")

    results = {}
    for label, kind in CONTROLLERS:
        for wn in noises:
            for v in speeds:
                results[label, wn, v] = second_half(case_scenario(v, wn, kind))
                print(f"{label:14s} noise {wn:<6g} speed {v:<5g} {results[label, wn, v]}", file=sys.stderr, flush=True)
    out("\n## Measured: severity of omega_2 / stuck fraction, second half of the contact "
        "(sandstone, lightly damped, seed 1)\n")
    for label, _ in CONTROLLERS:
        out(f"\n**{label}**\n")
        out("| encoder noise [rad/s] | " + " | ".join(f"{v:g} rad/s" for v in speeds) + " |")
        out("|---|" + "---|" * len(speeds))
        for wn in noises:
            cells = []
            for v in speeds:
                res = results[label, wn, v]
                sev = res["severity"]
                cell = f"{sev:.3f} / {res['stuck']:.2f}" if math.isfinite(sev) else f"stuck / {res['stuck']:.2f}"
                if label == "surface-state":
                    cell += f" {res['rock']}"
                cells.append(cell)
            out(f"| {wn:g} | " + " | ".join(cells) + " |")
    out("\n**surface-state: ratio severity / (sd / mean) of omega_2** (what turns a bit-speed sd into a severity; "
        "runs with noise)\n")
    out("| encoder noise [rad/s] | " + " | ".join(f"{v:g} rad/s" for v in speeds) + " |")
    out("|---|" + "---|" * len(speeds))
    for wn in noises:
        if wn == 0:
            continue
        cells = []
        for v in speeds:
            res = results["surface-state", wn, v]
            ok = math.isfinite(res["severity"]) and res.get("omega_2_sd", 0) > 0
            cells.append(f"{res['severity'] * res['omega_2_mean'] / res['omega_2_sd']:.2f}" if ok else "-")
        out(f"| {wn:g} | " + " | ".join(cells) + " |")
    ratios = [results["surface-state", wn, v]["severity"] * results["surface-state", wn, v]["omega_2_mean"]
              / results["surface-state", wn, v]["omega_2_sd"] for wn in noises if wn > 0 for v in speeds
              if math.isfinite(results["surface-state", wn, v]["severity"])
              and results["surface-state", wn, v].get("omega_2_sd", 0) > 0]
    ratio = min(ratios) if ratios else 2.0
    out(f"\n**Severity floor = {ratio:.2f} x floor sd / speed** (the smallest ratio above, measured on this "
        "controller's runs; the floor sd itself bounds every causal controller on omega_1)\n")
    out("| encoder noise [rad/s] | " + " | ".join(f"{v:g} rad/s" for v in speeds) + " |")
    out("|---|" + "---|" * len(speeds))
    for i, wn in enumerate(FLOOR_NOISES):
        out(f"| {wn:g} | " + " | ".join(f"{ratio * floor[i, j] / v:.3f}" for j, v in enumerate(speeds)) + " |")
    text = "\n".join(lines) + "\n"
    print(text)

    def write_png(path):
        plt = pyplot()
        n = len(CONTROLLERS) + 1
        fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 4.4), constrained_layout=True)
        ticks = [f"{v:g}\n{float(sandstone.friction_slope(v)):+.1f}" for v in speeds]

        def panel(ax, grid, rows, title):
            im = ax.imshow(np.minimum(grid, 0.2), origin="lower", aspect="auto", cmap="RdYlGn_r", vmin=0.0, vmax=0.2)
            for i in range(grid.shape[0]):
                for j in range(grid.shape[1]):
                    text = "stuck" if not math.isfinite(grid[i, j]) else (">1" if grid[i, j] > 1 else f"{grid[i, j]:.3f}")
                    ax.text(j, i, text, ha="center", va="center", fontsize=7)
            ax.set_xticks(range(len(speeds)), ticks, fontsize=8)
            ax.set_yticks(range(len(rows)), [f"{w:g}" for w in rows], fontsize=8)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("speed [rad/s] / sandstone slope [Nm s/rad]", fontsize=8)
            return im

        for k, (ax, (label, _)) in enumerate(zip(axes, CONTROLLERS)):
            grid = np.array([[results[label, wn, v]["severity"] for v in speeds] for wn in noises])
            panel(ax, grid, noises, f"{label}: severity, 2nd half of contact")
            if k == 0:
                ax.set_ylabel("encoder noise [rad/s] (+0.5 Nm torque noise)", fontsize=8)
        im = panel(axes[-1], ratio * floor / np.array(speeds), FLOOR_NOISES,
                   f"floor: {ratio:.2f} x min bit-speed sd / speed")
        axes[-1].set_ylabel("encoder noise [rad/s]", fontsize=8)
        fig.colorbar(im, ax=axes, shrink=0.8, label="severity (colour clipped at 0.2)")
        save_figure(fig, path, dpi=100, force=args["force"])

    write_text(targets[0], "# Surface-only limit map (tools/surface_limit_map.py)\n\n" + text, force=args["force"])
    write_png(targets[1])
    return 0


if __name__ == "__main__":
    sys.exit(main())
