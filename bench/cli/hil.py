"""The HIL commands: ``drillbench hil``, ``drillbench emulate-drive`` and ``drillbench can-hub``."""

from __future__ import annotations

import asyncio
import json
import signal
import sys
import threading

from bench.cli.argtypes import positive_float
from bench.cli.tables import hil_table
from bench.model.rocks import NO_CONTACT
from hil import rt
from hil.bus import DEFAULT_HUB_PORT, open_bus
from hil.drive import emulator_class, known_protocols
from hil.emulated_drive import parse_rock_schedule, schedule_from_scenario, serve
from hil.emulator_plant import make_plant, scenario_plant
from hil.errors import BusError
from hil.hub import Hub
from hil.liveview.process import live_view
from hil.rig import load_rig
from hil.run import DEFAULT_SCENARIO, hil_run

# ---------------------------------------------------------------- drillbench hil


def configure_hil(parser):
    parser.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                        help=f"scenario name in data/scenarios/ or TOML path (default {DEFAULT_SCENARIO})")
    parser.add_argument("--bus", default="virtual",
                        help="bus config: TOML path or built-in virtual, loopback, can0, vcan0 (default virtual:"
                             " emulated drive in this process)")
    parser.add_argument("--rig", default="paper-rig", help="rig profile in data/rigs/ (default paper-rig)")
    parser.add_argument("--duration", type=float, default=None, help="run length in s (default: the scenario's)")
    parser.add_argument("--rocks", default=None,
                        help="emulated drive only: override the scenario's rocks, e.g. '1.5:granite,3:sandstone'"
                             " (rig scale, run time)")
    parser.add_argument("--plant", choices=("auto", "fmu", "rigid"), default="auto",
                        help="emulated drive only: plant model (auto: DrillString FMU when available)")
    parser.add_argument("--no-predictor", action="store_true",
                        help="do not compensate the one-period command delay (for comparison)")
    parser.add_argument("--watchdog-cycles", type=int, default=None, help="override the rig profile's watchdog")
    parser.add_argument("--out", default=None, help="output folder (default hil-runs/hil-SCENARIO-TIMESTAMP)")
    parser.add_argument("--force", action="store_true", help="replace --out if it exists")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--view", action="store_true",
                        help="serve a live view of the run on 127.0.0.1 (speeds, torques, rock, timing, stop button)")
    parser.add_argument("--view-port", type=int, default=0, help="port of --view (default 0: any free port)")
    parser.add_argument("--virtual-clock", action="store_true",
                        help="in-process emulated drive: run the cycles back to back on a free-running virtual"
                             " clock (the same plant, samples and files; no timing measured)")
    _add_realtime_options(parser, "the loop")


def _add_realtime_options(parser, what):
    parser.add_argument("--realtime", action="store_true",
                        help=f"real-time mode for {what}: SCHED_FIFO, locked memory, no garbage collection in the"
                             " loop (each step falls back with a message where the process may not; docs/hil.md)")
    parser.add_argument("--rt-priority", type=int, default=rt.DEFAULT_PRIORITY,
                        help=f"SCHED_FIFO priority with --realtime (default {rt.DEFAULT_PRIORITY})")
    parser.add_argument("--cpu", type=int, default=None, help="pin every thread to this CPU number")


def run_hil(args) -> int:
    # SIGINT / SIGTERM: bench.cli.main's stop_signals context; hil_run turns the first into the loop's
    # quick stop and disable and notes the later ones
    with live_view(args.view, args.view_port,
                   on_url=lambda url: print(f"drillbench hil: live view at {url} (stop button = Ctrl-C)",
                                            file=sys.stderr, flush=True)) as monitor:
        summary = hil_run(scenario=args.scenario, bus=args.bus, rig=args.rig, duration_s=args.duration,
                          out_dir=args.out, rocks=args.rocks, plant=args.plant,
                          watchdog_cycles=args.watchdog_cycles, make_plots=not args.no_plots, force=args.force,
                          predictor=not args.no_predictor, monitor=monitor,
                          realtime=args.realtime, rt_priority=args.rt_priority, cpu=args.cpu,
                          virtual_clock=args.virtual_clock,
                          on_log=lambda path: print(f"drillbench hil: logging every cycle to {path}",
                                                    file=sys.stderr, flush=True))
    print(json.dumps(summary, indent=2) if args.json else hil_table(summary))
    if summary["setup"]["interrupted"]:
        return 130
    stop = summary["setup"]["stop"]
    if stop and stop["reason"] not in ("end of run",):
        print(f"drillbench hil: stopped ({stop['reason']}): {stop['detail']}; the drive got quick stop"
              f" ({stop['drive_state_after_quick_stop']}), then disable ({stop['drive_state_after']}); everything up to the stop is in {summary['setup']['log']}"
              " and beside it", file=sys.stderr)
        return 1
    return 0


# ---------------------------------------------------------------- drillbench emulate-drive


def configure_emulate_drive(parser):
    parser.add_argument("--bus", default="loopback", help="bus config: path or built-in name (default loopback)")
    parser.add_argument("--rig", default=None,
                        help="rig profile in data/rigs/ (default paper-rig, or with --protocol the first profile"
                             " of that protocol)")
    parser.add_argument("--protocol", default=None,
                        help="drive protocol to emulate (default: the rig profile's drive.protocol; built in:"
                             " cia402, odrive-cansimple)")
    parser.add_argument("--scenario", default=None,
                        help="take the rock schedule from this scenario's formation (e.g. paper-hil), and its"
                             " [plant_fmu] as the plant if it names one")
    parser.add_argument("--rocks", default="0:none",
                        help="rock contact over run time, e.g. '0:none,20:granite,30:sandstone' (rig scale;"
                             " ignored with --scenario)")
    parser.add_argument("--plant", choices=("auto", "fmu", "rigid"), default="auto",
                        help="plant model (auto: the DrillString FMU when available)")
    parser.add_argument("--duration", type=positive_float, default=None, help="exit after this many seconds")
    parser.add_argument("--emulate-rock", default=None, metavar="FILE",
                        help="for drillbench campaign: this rock (TOML, database rock format) under the bit, plus the"
                             " rig's bearing/seal friction; the drive's sample lift lifts it (replaces --rocks)")
    _add_realtime_options(parser, "the drive (its CAN receive thread runs the plant)")


def _emulated_rig(rig_name, protocol):
    """The rig profile to emulate: ``--rig`` (checked against ``--protocol``) or the first of ``--protocol``."""
    from bench.errors import DatabaseError
    from bench.model.rig import load_rig as load_profile
    from bench.model.rig import rig_names

    if protocol is not None and protocol not in known_protocols():
        raise DatabaseError(f"--protocol {protocol!r} is not one of {', '.join(known_protocols())}")
    if rig_name is None and protocol is not None:
        rig_name = next((n for n in rig_names() if load_profile(n).protocol == protocol), None)
        if rig_name is None:
            raise DatabaseError(f"--protocol {protocol}: no rig profile in data/rigs/ uses it (give --rig)")
    rig = load_rig(rig_name or "paper-rig")
    if protocol is not None and rig.protocol != protocol:
        raise DatabaseError(f"--protocol {protocol}: rig profile {rig.name} speaks {rig.protocol}")
    return rig


def run_emulate_drive(args) -> int:
    rt.check_options(args.rt_priority, args.cpu)
    rig = _emulated_rig(args.rig, args.protocol)
    scenario = None
    if args.scenario:
        from bench.sim.scenario import load_scenario
        scenario = load_scenario(args.scenario)
        schedule = schedule_from_scenario(scenario, rig)
    else:
        schedule = parse_rock_schedule(args.rocks)
    bus = open_bus(args.bus)
    if args.emulate_rock:
        from hil.emulated_rock import emulated_rock_drive, load_rock_file
        drive = emulated_rock_drive(bus, rig, load_rock_file(args.emulate_rock), args.plant)
    else:
        # a scenario with a [plant_fmu] runs that FMU as the drive's plant
        plant = (scenario_plant(scenario, rig) if scenario is not None and scenario.plant_fmu is not None
                 else make_plant(rig.plant, NO_CONTACT, args.plant))
        drive = emulator_class(rig.protocol)(bus, rig, plant=plant, rock_schedule=schedule)
    stop = threading.Event()
    # `kill` stops it like Ctrl-C (as can-hub). Not ``stop.set()`` in the handler: the handler runs in the
    # main thread, which waits on ``stop`` inside ``serve``; caught there while it holds the Event's lock,
    # ``set`` waits for that lock forever (the process then never ends)
    signal.signal(signal.SIGTERM, _interrupt)
    drive.start()
    print(f"emulate-drive: {rig.protocol} node {rig.drive.node_id} on {args.bus}, plant {type(drive.plant).__name__},"
          " ready", flush=True)
    try:
        # open-ended: the collector is only frozen, not disabled (keep_gc)
        with rt.loop_context(args.realtime, priority=args.rt_priority, cpu=args.cpu, keep_gc=True):
            serve(drive, stop, args.duration)   # raises BusError once the bus died and the motor stopped
    except BusError as exc:
        # a failed run, not refused input: exit 1 (the CLI's DrillbenchError rule would give 2)
        print(f"drillbench emulate-drive: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    finally:
        drive.close()
    print(f"emulate-drive: {drive.cycles} drive cycles, final state {drive.state}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------- drillbench can-hub


def configure_can_hub(parser):
    parser.add_argument("--port", type=int, default=None,
                        help=f"TCP port (default: the --bus config's, else {DEFAULT_HUB_PORT})")
    parser.add_argument("--bus", default=None,
                        help="a socketcand bus config: the hub listens on its host/port and, if it has a"
                             " token / token_file, requires that token from every client (docs/hil.md)")
    _add_realtime_options(parser, "the hub (it forwards every frame)")


def _interrupt(*_):
    raise KeyboardInterrupt


def run_can_hub(args) -> int:
    signal.signal(signal.SIGTERM, _interrupt)     # `kill` stops it like Ctrl-C
    rt.check_options(args.rt_priority, args.cpu)
    cfg: dict = {"host": "127.0.0.1", "port": DEFAULT_HUB_PORT, "token": None}
    if args.bus is not None:
        from hil.bus import load_bus_config

        cfg = load_bus_config(args.bus)
        if cfg["interface"] != "socketcand":
            raise BusError(f"--bus {args.bus}: the hub serves socketcand bus configs, not {cfg['interface']!r}")
    hub = Hub(cfg["host"], cfg["port"] if args.port is None else args.port, cfg["token"])

    async def main():
        await hub.start()
        print(f"can-hub: socketcand hub listening on {hub.host}:{hub.port}"
              f"{' (token required)' if hub.token else ''} (Ctrl-C stops)", flush=True)
        await hub.serve_forever()

    try:
        with rt.loop_context(args.realtime, priority=args.rt_priority, cpu=args.cpu, keep_gc=True):
            asyncio.run(main())
    except KeyboardInterrupt:
        print(f"can-hub: stopped after forwarding {hub.frames_forwarded} frames")
    return 0
