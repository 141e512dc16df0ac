"""Rock-sample campaigns on the rig over CAN: the paper's measurement procedure as a bench run.

A campaign is the speed programme of the rig profile's ``[campaign]`` table (plateaus in both
directions across the Stribeck region and beyond), run twice through the same ``Drive`` interface,
safety layer and real-time loop (``hil.realtime.run_loop``) as ``drillbench hil``: once with the
sample lifted (the no-load run: bearing and seal friction only) and once engaged. Each run is
recorded every cycle and written in the format ``drillbench fit`` reads (``bench.ingest.fit``):

    OUT/ROCK-noload.csv + .toml    the no-load run (rock = "none")
    OUT/ROCK.csv + .toml           the loaded run (no_load_run = "ROCK-noload.csv")
    OUT/ROCK-noload.asc, ROCK.asc  the raw CAN traffic of each run (python-can ASC log)
    OUT/cycles/ROCK*.csv           the loop's own cycle logs (hil.realtime columns)

Both CSVs are rewritten atomically after every complete plateau (in a background thread, so the
loop never formats or writes them), so an interrupted campaign keeps every complete plateau; the
last write of an interrupted run ends at the end of its last complete plateau.

The speed controller (``CampaignSpeedController``) is a PI on the measured motor speed with
acceleration feed-forward and conditional-integration anti-windup, tuned from the rig's inertia
for a 25 rad/s crossover with the integral corner a fifth of it. Why this one for friction
measurement: (1) the integrator alone supplies the friction torque at every plateau, so the
steady-state speed error is zero whatever the rock (what the plateau detector of ``fit`` needs);
(2) the proportional gain J * 25 rad/s = 0.11 Nm s/rad is more than twice the steepest negative
damping of the Stribeck drop of any rock in the database (marble: 0.046 Nm s/rad), so the loop
stays damped on the slow plateaus where an untuned loop would stick-slip; (3) the feed-forward
J * d omega_ref/dt makes the ramps leave no integrator transient, so the plateaus settle in
about 0.3 s; (4) with one period of transport delay and the converter lag (tau_pc = 10 ms) the
phase margin stays above 40 degrees. The programme runs fastest plateau first in each direction,
so the bit never has to break loose at a slow plateau (a breakaway is a step the PI cannot follow).
"""

from __future__ import annotations

import gc
import math
import queue
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from bench.errors import DatabaseError, DrillbenchError
from bench.ingest import riglog
from bench.ingest.fit import PlateauSettings
from bench.util import signals
from bench.util.tomlio import read_toml
from bench.util.validate import check_number

from . import rt
from .clock import EMULATED_DRIVE_TIMEOUT_S, FreeRunningClock
from .errors import HilError
from .loop_controller import LoopController

if TYPE_CHECKING:
    from bench.ingest.fit import RunFit
    from bench.model.rocks import Rock

# ---------------------------------------------------------------------------------------------------
# the programme

SPEED_LOOP_BANDWIDTH_RAD_S = 25.0     # crossover of the speed PI on the rig's inertia
SPEED_LOOP_SETTLE_S = 0.3             # a plateau's speed is within the fit's band this long after its ramp
SPEED_MARGIN = 0.8                    # fastest plateau at most this share of the rig's overspeed limit
SLOWEST_IN_VELOCITY_UNITS = 10        # slowest plateau: 10 steps of the drive's speed resolution (10 % resolution)
END_REST_S = 0.5                      # standstill after the last ramp, before the run ends


class CampaignError(HilError):
    """A campaign the rig cannot run, or files it would overwrite (raised before the drive is enabled)."""


@dataclass(frozen=True)
class Plateau:
    """One constant-speed hold: its index in the run, speed [rad/s] and programme times [s]."""

    index: int
    omega_rad_s: float
    t_start_s: float      # the hold starts (the ramp before it has ended)
    t_end_s: float


@dataclass(frozen=True)
class Programme:
    """The speed programme of one run: plateau speeds (magnitudes, rad/s), hold [s], order, directions.

    ``order`` "descending" runs the fastest plateau first in each direction (the default: the bit never
    breaks loose at a slow plateau), "ascending" the slowest first, "as-given" the list's order.
    ``directions`` is a tuple of +1 / -1. Ramps between plateaus have at most ``max_accel_rad_s2`` and
    last at least ``min_ramp_s``.
    """

    speeds_rad_s: tuple
    hold_s: float
    directions: tuple = (1, -1)
    order: str = "descending"
    max_accel_rad_s2: float = 4.0
    min_ramp_s: float = 0.3
    no_load_run: bool = True
    engage: str = "drive"

    def ordered_speeds(self) -> list:
        if self.order == "descending":
            return sorted(self.speeds_rad_s, reverse=True)
        if self.order == "ascending":
            return sorted(self.speeds_rad_s)
        return list(self.speeds_rad_s)

    def knots(self):
        """(t [s], omega_ref [rad/s]) of the programme, interpolated linearly, and its plateaus."""
        t, w, plateaus = [0.0], [0.0], []
        for sign in self.directions:
            for speed in self.ordered_speeds():
                target = sign * speed
                ramp = max(self.min_ramp_s, abs(target - w[-1]) / self.max_accel_rad_s2)
                plateaus.append(Plateau(len(plateaus), target, t[-1] + ramp, t[-1] + ramp + self.hold_s))
                t += [t[-1] + ramp, t[-1] + ramp + self.hold_s]
                w += [target] * 2
        ramp = max(self.min_ramp_s, abs(w[-1]) / self.max_accel_rad_s2)
        t += [t[-1] + ramp, t[-1] + ramp + END_REST_S]
        w += [0.0, 0.0]
        return np.array(t), np.array(w), plateaus

    @property
    def plateaus(self) -> list:
        return self.knots()[2]

    @property
    def duration_s(self) -> float:
        return float(self.knots()[0][-1])

    def as_dict(self) -> dict:
        return {"speeds_rad_s": [float(s) for s in self.speeds_rad_s], "hold_s": self.hold_s,
                "order": self.order, "directions": ["positive" if d > 0 else "negative" for d in self.directions],
                "max_accel_rad_s2": self.max_accel_rad_s2, "no_load_run": self.no_load_run, "engage": self.engage}


def min_hold_s(settings: PlateauSettings = PlateauSettings()) -> float:
    """The shortest hold the fit can use: the speed loop settles, then the fit's smoothing and steadiness
    windows eat half their length at each end, and what is left must be a plateau of ``min_duration_s``."""
    return SPEED_LOOP_SETTLE_S + settings.smooth_s + settings.window_s + settings.min_duration_s


_DIRECTIONS = {"positive": 1, "negative": -1}


def programme_from_profile(rig) -> Programme:
    """The ``[campaign]`` table of the rig profile (``data/rigs/NAME.toml``) as a ``Programme``."""
    source = str(rig.path) if rig.path else rig.name
    doc = read_toml(rig.path, "rig profile", DatabaseError).get("campaign") if rig.path else None
    if not isinstance(doc, dict):
        raise DatabaseError(f"rig profile {source} has no [campaign] table (the measurement programme)")
    where = f"rig profile {source}: field 'campaign.%s'"
    speeds = doc.get("speeds_rad_s")
    if not isinstance(speeds, list) or not speeds:
        raise DatabaseError(where % "speeds_rad_s" + " must be a non-empty list of speeds [rad/s]")
    speeds = tuple(check_number(s, where % "speeds_rad_s", DatabaseError, bound="> 0") for s in speeds)
    directions = doc.get("directions", ["positive", "negative"])
    if not isinstance(directions, list) or not directions or any(d not in _DIRECTIONS for d in directions):
        raise DatabaseError(where % "directions" + f" must list 'positive' and/or 'negative' (got {directions!r})")
    order = doc.get("order", "descending")
    if order not in ("descending", "ascending", "as-given"):
        raise DatabaseError(where % "order" + f" must be descending, ascending or as-given (got {order!r})")
    engage = doc.get("engage", "drive")
    if engage not in ("drive", "operator"):
        raise DatabaseError(where % "engage" + f" must be 'drive' (the drive lifts the sample) or 'operator'"
                            f" (got {engage!r})")
    no_load = doc.get("no_load_run", True)
    if not isinstance(no_load, bool):
        raise DatabaseError(where % "no_load_run" + f" must be true or false (got {no_load!r})")
    return Programme(
        speeds_rad_s=speeds, hold_s=check_number(doc.get("hold_s"), where % "hold_s", DatabaseError, bound="> 0"),
        directions=tuple(_DIRECTIONS[d] for d in directions), order=order,
        max_accel_rad_s2=check_number(doc.get("max_accel_rad_s2", 4.0), where % "max_accel_rad_s2", DatabaseError,
                                      bound="> 0"),
        no_load_run=no_load, engage=engage)


def parse_speeds(text: str) -> tuple:
    """``"3,2,1.2,0.5"`` -> (3.0, 2.0, 1.2, 0.5) [rad/s]; refuses what is not a positive number."""
    speeds = []
    for item in filter(None, (s.strip() for s in str(text).split(","))):
        try:
            value = float(item)
        except ValueError:
            raise CampaignError(f"--speeds: {item!r} is not a number (give speeds in rad/s, e.g. 3,2,1,0.5)") from None
        if not math.isfinite(value) or value <= 0:
            raise CampaignError(f"--speeds: {item!r} must be a positive speed magnitude in rad/s"
                                " (both directions come from the programme)")
        speeds.append(value)
    if not speeds:
        raise CampaignError("--speeds: no speeds given")
    return tuple(speeds)


def check_programme(programme: Programme, rig, settings: PlateauSettings = PlateauSettings()) -> None:
    """Refuse a programme the rig cannot run or the fit cannot use (``CampaignError`` naming the problem)."""
    fastest = max(programme.speeds_rad_s)
    limit = SPEED_MARGIN * rig.max_speed_rad_s
    if fastest > limit:
        raise CampaignError(f"plateau speed {fastest:g} rad/s is beyond what rig {rig.name} can run: at most"
                            f" {SPEED_MARGIN:.0%} of its overspeed limit {rig.max_speed_rad_s:g} rad/s ="
                            f" {limit:g} rad/s (limits.max_speed_rad_s)")
    slowest = min(programme.speeds_rad_s)
    floor = max(SLOWEST_IN_VELOCITY_UNITS * rig.speed_resolution_rad_s, 2 * settings.omega_min_rad_s)
    if slowest < floor:
        raise CampaignError(f"plateau speed {slowest:g} rad/s is too slow for rig {rig.name}: its velocity"
                            f" feedback resolves {rig.speed_resolution_rad_s:g} rad/s, plateaus need at least"
                            f" {floor:g} rad/s")
    shortest = min_hold_s(settings)
    if programme.hold_s < shortest:
        raise CampaignError(f"hold of {programme.hold_s:g} s per plateau is too short to settle: the speed loop"
                            f" needs {SPEED_LOOP_SETTLE_S:g} s and the fit's plateau detection"
                            f" {shortest - SPEED_LOOP_SETTLE_S:g} s more (at least {shortest:g} s)")
    J = rig.plant.J_M + rig.plant.J_L
    if J * programme.max_accel_rad_s2 > 0.25 * rig.max_torque_Nm:
        raise CampaignError(f"ramps of {programme.max_accel_rad_s2:g} rad/s^2 need {J * programme.max_accel_rad_s2:.3g}"
                            f" Nm of inertia torque, more than a quarter of rig {rig.name}'s"
                            f" {rig.max_torque_Nm:g} Nm (the rest is for the friction)")
    n = len(programme.speeds_rad_s) * len(programme.directions)
    if n < 6:
        raise CampaignError(f"the programme has {n} plateau(s); the fit of eq. (3) needs at least 6")
    if len(set(programme.speeds_rad_s)) != len(programme.speeds_rad_s):
        raise CampaignError(f"the programme lists a speed twice: {list(programme.speeds_rad_s)}")


# ---------------------------------------------------------------------------------------------------
# recording


class RunRecorder:
    """The samples of one run in ``drillbench fit``'s format, rewritten atomically after each plateau.

    ``add(t_s, omega, current)`` from the loop (O(1)); ``plateau_done(n)`` queues a write of every
    sample so far (done by a background thread: the loop never formats or writes); ``close(complete)``
    writes the last version: all samples when the run is complete, else up to the end of the last
    complete plateau.
    """

    def __init__(self, csv_path: Path, sidecar: dict, plateaus: list):
        self.csv_path = Path(csv_path)
        self.sidecar = dict(sidecar)
        self.plateaus = plateaus
        self.t: list[float] = []
        self.omega: list[float] = []
        self.current: list[float] = []
        self.complete_plateaus = 0
        self._text: list[str] = []            # formatted lines so far
        self._formatted = 0
        self._queue: queue.Queue[tuple[int, int, bool] | None] = queue.Queue()
        self._error = None
        self._thread = threading.Thread(target=self._work, name=f"recorder-{self.csv_path.stem}", daemon=True)
        self._thread.start()

    def add(self, t_s: float, omega_rad_s: float, current_A: float) -> None:
        self.t.append(t_s)
        self.omega.append(omega_rad_s)
        self.current.append(current_A)

    def plateau_done(self, count: int) -> None:
        self.complete_plateaus = count
        self._queue.put((len(self.t), count, False))

    def _format_until(self, n: int) -> None:
        for i in range(self._formatted, n):
            self._text.append(riglog.format_row(self.t[i], self.omega[i], self.current[i], time_decimals=4))
        self._formatted = max(self._formatted, n)

    def _write(self, n: int, plateaus: int, complete: bool) -> None:
        self._format_until(n)
        side = {**self.sidecar, "plateaus_complete": plateaus, "plateaus_planned": len(self.plateaus),
                "run_complete": complete}
        riglog.write_log(self.csv_path, self._text[:n], side,
                         comment=f"drillbench campaign: {plateaus} of {len(self.plateaus)} plateaus complete"
                                 f"{'' if complete else ' (run not finished)'}")

    def _work(self):
        while True:
            job = self._queue.get()
            if job is None:
                return
            try:
                self._write(*job)
            except Exception as exc:         # reported by close(); the loop must not die of a full disk
                self._error = exc

    def close(self, complete: bool) -> int:
        """Write the final version (synchronously); returns the number of samples kept."""
        self._queue.put(None)
        self._thread.join()
        if complete:
            n, plateaus = len(self.t), len(self.plateaus)
        else:
            plateaus = self.complete_plateaus
            end = self.plateaus[plateaus - 1].t_end_s if plateaus else -math.inf
            n = int(np.searchsorted(np.asarray(self.t), end + 1e-9, side="right")) if plateaus else 0
        if n >= 2:
            self._write(n, plateaus, complete)
        if self._error is not None:
            raise HilError(f"writing {self.csv_path} failed during the run: {self._error}")
        return n


# ---------------------------------------------------------------------------------------------------
# the speed controller


class CampaignSpeedController(LoopController):
    """Speed PI with acceleration feed-forward on the programme (see the module docstring for why).

    Programme time is the drive's sample clock: (feedback.cycle - first cycle) * control period of the rig,
    so a skipped or compressed wall-clock cycle does not shift the programme against the plant.
    Every sample with feedback goes to ``recorder``; each finished plateau triggers its write.
    """

    log_columns = ("omega_ref", "T_ref", "T_el_meas", "plateau", "programme_t_s")

    def __init__(self, programme: Programme, rig, recorder: RunRecorder | None = None,
                 bandwidth_rad_s: float = SPEED_LOOP_BANDWIDTH_RAD_S):
        self.programme = programme
        self.knots_t, self.knots_w, self.plateaus = programme.knots()
        self.slopes = np.diff(self.knots_w) / np.diff(self.knots_t)
        self.period_s = rig.period_s
        self.k_t = rig.torque_constant_Nm_per_A
        self.J = rig.plant.J_M + rig.plant.J_L
        self.k_p = self.J * bandwidth_rad_s                  # crossover bandwidth on J s omega = T
        self.k_i = self.k_p * bandwidth_rad_s / 5.0          # integral corner a fifth of the crossover
        self.limit_Nm = rig.max_torque_Nm
        self.recorder = recorder
        self.integral = 0.0
        self.first_cycle = None
        self.t_s = 0.0
        self.done_plateaus = 0
        self._row: tuple = ("",) * len(self.log_columns)

    @property
    def finished(self) -> bool:
        """The programme has run to its end (the loop may stop)."""
        return self.t_s >= self.knots_t[-1] - 1e-9

    def _reference(self, t: float):
        omega_ref = float(np.interp(t, self.knots_t, self.knots_w))
        i = min(max(int(np.searchsorted(self.knots_t, t, side="right")) - 1, 0), len(self.slopes) - 1)
        return omega_ref, float(self.slopes[i]) if t < self.knots_t[-1] else 0.0

    def __call__(self, t_s: float, feedback) -> float:
        if self.first_cycle is None:
            self.first_cycle = feedback.cycle
        t = (feedback.cycle - self.first_cycle) * self.period_s
        self.t_s = t
        omega_ref, alpha_ref = self._reference(t)
        error = omega_ref - feedback.omega_1
        T = self.k_p * error + self.integral + self.J * alpha_ref
        if abs(T) < self.limit_Nm:
            self.integral += self.k_i * error * self.period_s     # conditional integration: no windup
        else:
            T = math.copysign(self.limit_Nm, T)
        if self.recorder is not None:
            self.recorder.add(t, feedback.omega_1, feedback.current)
        while self.done_plateaus < len(self.plateaus) and t >= self.plateaus[self.done_plateaus].t_end_s - 1e-9:
            self.done_plateaus += 1
            if self.recorder is not None:
                self.recorder.plateau_done(self.done_plateaus)
        current_plateau = next((p.index for p in self.plateaus if p.t_start_s <= t <= p.t_end_s), -1)
        self._row = (omega_ref, T, feedback.current * self.k_t, current_plateau, t)
        return T

    def log_values(self):
        return self._row


class CampaignMonitor:
    """The loop's monitor for one campaign run: ends the loop normally when the programme is done
    (``run_complete``), passes every cycle on to a live view (``hil.liveview.LiveState``) if there is one,
    and the live view's stop button on to the loop (``stop_requested``: a quick stop)."""

    def __init__(self, controller: CampaignSpeedController, live=None, last: bool = True):
        self.controller = controller
        self.live = live
        self.last = last              # the campaign's last run: only then is the live view's run finished

    def publish(self, record: dict) -> None:
        if self.live is not None:
            self.live.publish(record)

    def stop_requested(self):
        return self.live.stop_requested() if self.live is not None else None

    def run_complete(self):
        return PROGRAMME_COMPLETE if self.controller.finished else None

    def finish(self, report) -> None:
        if self.live is not None and (self.last or report.get("detail") != PROGRAMME_COMPLETE):
            self.live.finish(report)


PROGRAMME_COMPLETE = "programme complete"


# ---------------------------------------------------------------------------------------------------
# one campaign end to end


@dataclass
class CampaignResult:
    """What a campaign did: its folder, each run's files and counts, the fit (None if not reached)."""

    rock: str
    out_dir: Path
    status: str                     # "complete", "interrupted" or "stopped" (safety)
    runs: dict = field(default_factory=dict)      # "no-load" / "loaded" -> run info (files, plateaus, stop)
    fit: RunFit | None = None       # of the loaded run
    written_rock: Rock | None = None  # the Rock written to the database (--add-to-database)
    wall_s: float = 0.0
    stop: dict | None = None        # the stop report of the run that ended the campaign early
    interrupted_run: str | None = None

    def summary(self) -> dict:
        return {"rock": self.rock, "out_dir": str(self.out_dir), "status": self.status, "runs": self.runs,
                "fit": self.fit.fit.as_json() if self.fit is not None else None, "wall_s": round(self.wall_s, 3),
                "stop": self.stop, "interrupted_run": self.interrupted_run,
                "added_to_database": self.written_rock is not None}


def _stem(rock: str, loaded: bool) -> str:
    return rock if loaded else f"{rock}-noload"


def run_files(out_dir: Path, stem: str) -> list:
    """The files one run writes (CSV, sidecar, CAN log, cycle log)."""
    return [out_dir / f"{stem}.csv", out_dir / f"{stem}.toml", out_dir / f"{stem}.asc",
            out_dir / "cycles" / f"{stem}.csv"]


@signals.stop_signals()     # SIGINT / SIGTERM: one stop request, later ones noted (bench.util.signals)
def run_campaign(rock: str, *, bus="virtual", rig="paper-rig", out_dir=None, hold_s=None, speeds=None,
                 no_load=None, add_to_database=False, force=False, database=None, emulate_rock=None,
                 plant="auto", time_compression=1.0, lubricant="water", monitor=None, on_operator=None,
                 on_session=None, virtual_clock=False) -> CampaignResult:
    """Run the measurement programme on the drive, write both runs, fit, and optionally add the rock.

    Parameters
    ----------
    rock : str
        Name of the rock being measured (the loaded run's sidecar ``rock``; the database name).
    bus : str or dict
        Bus config (``hil.bus``); ``virtual`` runs an emulated drive in this process (needs ``emulate_rock``).
    rig : str or Path
        Rig profile; its ``[campaign]`` table is the programme.
    out_dir : str or Path, optional
        Folder of the runs (default ``campaigns/ROCK-TIMESTAMP``).
    hold_s, speeds : optional
        Overrides of the programme's hold [s] and plateau speeds (magnitudes, rad/s).
    no_load : bool, optional
        Run the no-load run (default: the programme's ``no_load_run``). Without it an existing
        ``ROCK-noload.csv`` in ``out_dir`` (from an earlier, interrupted campaign) is used.
    add_to_database, force, database :
        Write the fitted rock into the database (``database`` path, default data/rocks.toml); ``force``
        allows an existing rock name and replaces existing run files.
    emulate_rock : bench.model.rocks.Rock, optional
        The hidden rock of the in-process emulated drive.
    plant : {"auto", "fmu", "rigid"}
        The in-process emulated drive's plant.
    time_compression : float
        In-process emulated drive only: its cycles run this many times faster than the rig period in wall
        time (its plant is clocked by them, so the physics and the recorded times are those of the real rig).
    lubricant : str
        Written to the sidecars and the database.
    monitor : hil.liveview.LiveState, optional
        Sees every cycle; its stop request ends the campaign like Ctrl-C.
    on_operator : callable, optional
        ``on_operator(message)`` waits for the operator (rig profiles with ``engage = "operator"``).
    on_session : callable, optional
        ``on_session(kind, drive, emulated)`` after each run's drive is enabled (tests).
    virtual_clock : bool
        In-process emulated drive only: run the loop on a free-running virtual clock
        (``hil.clock.FreeRunningClock``): cycles back to back, as fast as the host computes them, with
        the same plant, samples and files as on the rig's period; no timing is measured.

    Returns
    -------
    CampaignResult
        With ``status`` "interrupted" or "stopped" the complete plateaus are on disk and ``fit`` is None.
    """
    import datetime as dt

    from bench.ingest.database import add_rocks
    from bench.ingest.fit import fit_run, rock_from_fit
    from bench.model.rocks import NO_CONTACT, default_database_path, load_database

    from .bus import load_bus_config, open_bus
    from .rig import load_rig

    wall0 = time.monotonic()
    rig_profile = load_rig(rig)
    programme = programme_from_profile(rig_profile)
    if hold_s is not None:
        programme = replace(programme, hold_s=check_number(hold_s, "--plateau-seconds (hold per plateau [s])",
                                                          CampaignError, bound="> 0"))
    if speeds is not None:
        programme = replace(programme, speeds_rad_s=parse_speeds(speeds) if isinstance(speeds, str) else tuple(speeds))
    if no_load is not None:
        programme = replace(programme, no_load_run=bool(no_load))
    check_programme(programme, rig_profile)
    if not rock or rock == NO_CONTACT.name or not all(c.isalnum() or c in "-_" for c in rock):
        raise CampaignError(f"rock name {rock!r}: use letters, digits, '-' and '_' (and not 'none')")
    db_path = Path(database) if database else default_database_path()
    if rock in load_database(db_path).names() and not force:
        raise CampaignError(f"rock {rock!r} is already in {db_path}; measure it under a new name or use --force")
    bus_cfg = load_bus_config(bus)
    emulate = bus_cfg["interface"] == "virtual"
    if check_number(time_compression, "--time-compression", CampaignError) < 1:
        raise CampaignError(f"time compression must be >= 1 (got {time_compression:g})")
    if emulate and emulate_rock is None:
        raise CampaignError("on the virtual bus the campaign runs the emulated drive in this process: give it a"
                            " rock to hide (--emulate-rock FILE)")
    if not emulate and emulate_rock is not None:
        raise CampaignError("--emulate-rock needs the in-process emulated drive (--bus virtual); on another bus"
                            " start `drillbench emulate-drive --emulate-rock FILE` instead")
    if not emulate and time_compression != 1:
        raise CampaignError("time compression is for the in-process emulated drive only: a real drive runs on"
                            " the rig's own period")
    if virtual_clock and (not emulate or time_compression != 1):
        raise CampaignError("the virtual clock is for the in-process emulated drive only, without time compression")
    clock = None
    if virtual_clock:
        clock = FreeRunningClock()
    if programme.engage == "operator" and on_operator is None:
        raise CampaignError(f"rig profile {rig_profile.name} has engage = 'operator' but nobody to ask")
    out = Path(out_dir) if out_dir else Path("campaigns") / f"{rock}-{dt.datetime.now():%Y%m%d-%H%M%S}"
    kinds = (["no-load"] if programme.no_load_run else []) + ["loaded"]
    existing = [p for kind in kinds for p in run_files(out, _stem(rock, kind == "loaded")) if p.exists()]
    if existing and not force:
        raise CampaignError(f"{', '.join(map(str, existing))} already exist(s); use --force to replace"
                            " (or another --out)")
    no_load_csv: Path | None
    no_load_csv = out / f"{_stem(rock, False)}.csv"
    if not programme.no_load_run and not no_load_csv.is_file():
        no_load_csv = None                 # a loaded run without subtraction
    elif not programme.no_load_run:        # resuming: the kept no-load run must be a complete one
        side = read_toml(no_load_csv.with_suffix(".toml"), "sidecar", CampaignError,
                         missing=f"{no_load_csv} has no sidecar {no_load_csv.with_suffix('.toml').name}")
        if side.get("run_complete") is False:
            raise CampaignError(f"{no_load_csv} is from an interrupted no-load run ({side.get('plateaus_complete')}"
                                f" of {side.get('plateaus_planned')} plateaus): run the no-load run again"
                                " (without --skip-no-load)")
    (out / "cycles").mkdir(parents=True, exist_ok=True)

    result = CampaignResult(rock=rock, out_dir=out, status="complete")
    emulated = None
    if emulate:
        from .emulated_rock import emulated_rock_drive

        emulated = emulated_rock_drive(open_bus(bus_cfg), rig_profile, emulate_rock, plant)
        emulated.time_compression = float(time_compression)
        emulated.start()
    try:
        for kind in kinds:
            loaded = kind == "loaded"
            stem = _stem(rock, loaded)
            sidecar = {"rock": rock if loaded else NO_CONTACT.name, "lubricant": lubricant,
                       "k_t_Nm_per_A": rig_profile.torque_constant_Nm_per_A,
                       "J_kgm2": rig_profile.plant.J_M + rig_profile.plant.J_L}
            if loaded and no_load_csv is not None:
                sidecar["no_load_run"] = no_load_csv.name
            sidecar.update({"source": "drillbench campaign", "rig": rig_profile.name,
                            "bus": bus_cfg.get("interface", ""), "sample_engaged": loaded,
                            "can_log": f"{stem}.asc", "cycle_log": f"cycles/{stem}.csv",
                            "date": dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat(),
                            "programme": programme.as_dict(), "time_compression": float(time_compression)})
            if clock is not None:
                sidecar["clock"] = "free-running virtual"
            info = _run_session(kind, out, stem, sidecar, programme, rig_profile, bus_cfg, emulated,
                                time_compression, monitor, on_operator, on_session, last=kind == kinds[-1],
                                clock=clock)
            result.runs[kind] = info
            if info["status"] != "complete":
                result.status, result.stop, result.interrupted_run = info["status"], info["stop"], kind
                break
            if kind != kinds[-1] and (sig := signals.take()):
                # this run is complete; the request came while it was wound up: the next one does not start
                nxt = kinds[kinds.index(kind) + 1]
                stop = {"reason": "interrupted", "detail": f"{_signal_detail(sig)} after the {kind} run was complete"}
                from .realtime import LoopResult

                result.runs[nxt] = {"status": "interrupted", "csv": str(out / f"{_stem(rock, nxt == 'loaded')}.csv"),
                                    "can_log": None, "cycle_log": None, "samples": 0, "plateaus_complete": 0,
                                    "plateaus_planned": len(programme.plateaus), "programme_s": programme.duration_s,
                                    "stop": stop, "timing": LoopResult().timing()}
                result.status, result.stop, result.interrupted_run = "interrupted", stop, nxt
                break
    finally:
        if emulated is not None:
            with signals.polled():     # a request now is taken below (before the fit)
                emulated.close()
    if result.status == "complete":
        try:
            signals.check()            # a request during the last run's wind-up: the fit is not started
            result.fit = fit_run(out / f"{rock}.csv")
        except KeyboardInterrupt as exc:
            # both runs are complete and kept: only the fit is missing (drillbench fit ROCK.csv does it)
            result.status, result.interrupted_run = "interrupted", "fit"
            result.stop = {"reason": "interrupted", "detail": f"{_signal_detail(exc)} during the fit"}
        except DrillbenchError as exc:
            raise type(exc)(f"{exc} (the runs are kept in {out})") from None
    if result.status != "complete":
        signals.take()                 # the campaign has ended anyway: a late request is only noted
    with signals.shielded():           # the record is written whole, whatever arrives meanwhile
        if result.status == "complete" and add_to_database:
            assert result.fit is not None  # a campaign is complete only once its loaded run is fitted
            result.written_rock = rock_from_fit(result.fit, rock)
            add_rocks(db_path, [result.written_rock], force=force)
        result.wall_s = time.monotonic() - wall0
        from bench.util.atomic import write_json

        write_json(out / "campaign.json", result.summary())
    return result


def _signal_detail(exc) -> str:
    """The stop report's detail for a stop request ``exc`` (a signal's name or a KeyboardInterrupt)."""
    from .realtime import SIGNAL_DETAIL

    return SIGNAL_DETAIL.get(str(exc), str(exc) or "Ctrl-C / SIGTERM")


COMPRESSED_WATCHDOG_S = EMULATED_DRIVE_TIMEOUT_S   # beyond it the emulated drive stops anyway


def watchdog_cycles_for(rig, compression: float) -> int:
    """Feedback watchdog [cycles]: the rig profile's on the rig's period. A time-compressed run (in-process
    emulated drive only) waits for each sample a fraction of a shorter period, so on a loaded host its
    misses come in longer runs of cycles: it gets COMPRESSED_WATCHDOG_S of wall time instead (with the
    profile's watchdog, compressed campaigns tripped on a loaded host: docs/results.md)."""
    if compression <= 1:
        return rig.watchdog_cycles
    return max(rig.watchdog_cycles, math.ceil(COMPRESSED_WATCHDOG_S * compression / rig.period_s))


def _run_session(kind, out, stem, sidecar, programme, rig, bus_cfg, emulated, compression, monitor,
                 on_operator, on_session, last, clock=None) -> dict:
    """One run (no-load or loaded): engage, enable, the loop under the speed PI, the files."""
    import can

    from .bus import open_bus
    from .drive import open_drive
    from .errors import DriveError
    from .realtime import run_loop
    from .safety import Safety

    loaded = kind == "loaded"
    recorder = RunRecorder(out / f"{stem}.csv", sidecar, programme.plateaus)
    controller = CampaignSpeedController(programme, rig, recorder)
    if monitor is not None:
        monitor.meta = {"source": "hil", "scenario": f"campaign {sidecar['rock'] if loaded else stem} ({kind} run)",
                        "rig": rig.name, "period_s": rig.period_s, "duration_s": programme.duration_s,
                        "layers": [], "vectors": {}, "bit_speed": "not measured", "string_torque": "not measured"}
    loop_monitor = CampaignMonitor(controller, monitor, last=last)
    asc_part = out / f".{stem}.part.asc"
    cycle_log = out / "cycles" / f"{stem}.csv"
    log_bus = open_bus(bus_cfg)            # a bus of its own: it hears the master's frames and the drive's
    logger = can.Logger(str(asc_part))
    notifier = can.Notifier(log_bus, [logger], timeout=0.1)
    loop = None
    try:
        drive = open_drive(open_bus(bus_cfg), rig)
        try:
            if programme.engage == "drive":
                drive.wait_ready()         # first (as enable() does): a socketcand link may still be connecting
                try:
                    drive.engage_sample(loaded)
                except DriveError as exc:
                    raise CampaignError(f"{exc}; a rig without a sample lift needs engage = 'operator' in its"
                                        f" [campaign] table") from None
            else:
                on_operator("mount the sample and engage the bit" if loaded
                            else "lift the bit off the sample (or remove the sample) for the no-load run")
            # before the enable: the axis is idle, a pause now costs nothing, while a full collection the
            # bring-up's allocations start just after the enable would stop the loop and, in this process,
            # the emulated drive's tick (docs/hil.md, "Time compression: the watchdog stays wall-clock")
            rt.settle_heap()
            try:
                drive.enable()
                if on_session is not None:
                    on_session(kind, drive, emulated)
                safety = Safety(drive, rig, watchdog_cycles_for(rig, compression))
            except BaseException:
                drive.disable()            # a half-done bring-up leaves no power stage on (never raises)
                raise
            loop = run_loop(drive, controller, safety, period_s=rig.period_s / compression,
                            duration_s=1.5 * programme.duration_s / compression + 2.0,
                            log_path=cycle_log, monitor=loop_monitor,
                            # free-running: a sample is awaited up to the drive's own SYNC timeout
                            # (the clock's feedback_timeout_s)
                            clock=clock)
        finally:
            gc.unfreeze()              # this run's heap is ordinary garbage-collected memory again
            with signals.polled():     # the wind-up: a stop request now is taken by run_campaign
                drive.close()
    except KeyboardInterrupt:
        if loop is not None:               # the loop handles its own; this is the bring-up or the files
            raise
    finally:
        with signals.polled():
            notifier.stop()
            logger.stop()
            log_bus.shutdown()
            asc_part.replace(out / f"{stem}.asc")
            complete = (loop is not None and controller.finished and loop.stop is None
                        and not loop.interrupted)
            kept = recorder.close(complete)
    if loop is None:    # Ctrl-C / SIGTERM while the drive was brought up: nothing ran, the campaign ends here
        from .realtime import LoopResult

        loop = LoopResult(interrupted=True, stop={"reason": "interrupted",
                                                  "detail": "Ctrl-C / SIGTERM while the drive was brought up"})
    stop = loop.stop
    status = "complete" if complete else "interrupted" if loop.interrupted else "stopped"
    return {"status": status, "csv": str(out / f"{stem}.csv"), "can_log": str(out / f"{stem}.asc"),
            "cycle_log": str(cycle_log) if cycle_log.is_file() else None, "samples": kept,
            "plateaus_complete": len(programme.plateaus) if complete else recorder.complete_plateaus,
            "plateaus_planned": len(programme.plateaus), "programme_s": programme.duration_s,
            "stop": None if complete else stop, "timing": loop.timing()}
