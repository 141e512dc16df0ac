"""An emulated ODrive axis speaking CAN Simple (``hil.odrive``), running a plant at rig scale.

The drive's clock. A tick thread runs every ``encoder_rate_ms`` (the loop period; divided by
``time_compression`` in wall time for time-compressed campaigns) and (1) steps the plant by one
period with the torque in force, a command that arrived during the period acting from its arrival
(the step is split there, on a 1 ms grid: ODrive applies an input at its next 8 kHz control
iteration), (2) runs the watchdog and the limits, (3) sends the cyclic messages of this tick:
Heartbeat every ``heartbeat_rate_ms``, then Get_Encoder_Estimates and Get_Iq. The plant time
advances by the nominal period per tick (a host pause stretches wall time, not plant time).

Axis states IDLE and CLOSED_LOOP_CONTROL (Set_Axis_State); in closed loop with VELOCITY_CONTROL and
VEL_RAMP the drive's speed loop follows Set_Input_Vel along its ramp (``vel_ramp_rate_rad_s2``: the
master's quick stop); with TORQUE_CONTROL and PASSTHROUGH the input torque is followed, clamped to the current limit (Set_Limits, never above the
rig's) times k_t, and cut while pushing beyond ``vel_limit`` (the torque-mode velocity limit). A
disarm (an error) sets its bit in the active errors and the disarm reason and goes to IDLE (the
motor coasts): WATCHDOG_TIMER_EXPIRED when no command came for ``watchdog_timeout_s`` of wall time in
closed loop (not divided by ``time_compression``: see ``_tick``), ESTOP_REQUESTED on Estop,
VELOCITY_LIMIT_VIOLATION above ``vel_limit_tolerance * vel_limit``,
an injected fault (``inject_fault``). Clear_Errors clears them unless the cause is still present;
closed loop is refused while an error is active.

Sample numbering (what ``rock_at_sample`` takes): the tick whose heartbeat first reports
CLOSED_LOOP_CONTROL after a closed-loop request carries sample 1, as the master counts
(``hil.odrive``: the messages of one tick arrive in order: heartbeat, encoder, Iq). The run clock
starts at the sample whose command is the first Set_Input_Torque after that: the plant step after
sample s runs at run time (s - s_0) * period; before it the bit is off bottom.
"""

from __future__ import annotations

import math
import struct
import threading
import time

import can

from bench.model.rig import RigProfile
from bench.model.rocks import NO_CONTACT

from .bus import BusErrorListener, close_bus
from .clock import EmulatorStalls
from .emulator_plant import make_plant
from .odrive import (
    CLEAR_ERRORS,
    CLOSED_LOOP_CONTROL,
    ESTOP,
    ESTOP_REQUESTED,
    GET_ENCODER_ESTIMATES,
    GET_ERROR,
    GET_IQ,
    HEARTBEAT,
    IDLE,
    PASSTHROUGH,
    RX_SDO,
    SET_AXIS_STATE,
    SET_CONTROLLER_MODE,
    SET_INPUT_TORQUE,
    SET_INPUT_VEL,
    SET_LIMITS,
    TORQUE_CONTROL,
    TURN_RAD,
    TX_SDO,
    VEL_RAMP,
    VELOCITY_CONTROL,
    VELOCITY_LIMIT_VIOLATION,
    WATCHDOG_TIMER_EXPIRED,
    can_id,
    check_rig,
    pack_floats,
    pack_heartbeat,
    pack_tx_sdo,
    pack_u32s,
    split_id,
    state_name,
    unpack_floats,
    unpack_rx_sdo,
    unpack_u32s,
)

SPLIT_GRID_S = 1e-3        # a command's arrival splits the plant step on this grid
SPEED_LOOP_GAIN = 0.5      # velocity control: K = 0.5 J / h (as the emulated CiA 402 drive's stop ramp)
SYSTEM_LEVEL = 0x2         # ODriveError bit used for injected faults


class EmulatedODrive:
    """The rig's ODrive axis on ``bus``; ``start()`` powers it on, ``close()`` leaves the bus.

    Parameters
    ----------
    bus : can.BusABC
        The bus (owned from ``start()`` on).
    rig : RigProfile
        With ``drive`` an ``hil.odrive.ODriveSettings``: node id, rates, watchdog, limits.
    plant : optional
        ``step(T_ref, dt) -> (omega_1, T_el, phi_1)``; default the rig's plant (``make_plant``).
    rock_schedule : sequence of (run time [s], Rock)
        Rock contact over the run clock.
    """

    def __init__(self, bus, rig: RigProfile, plant=None, rock_schedule=((0.0, NO_CONTACT),)):
        check_rig(rig, ValueError)
        self.rig = rig
        self.settings = rig.drive
        self.node_id = self.settings.node_id
        self.bus = bus
        self.k_t = rig.torque_constant_Nm_per_A
        self.plant = plant if plant is not None else make_plant(rig.plant, NO_CONTACT)
        self.rock_schedule = sorted(rock_schedule, key=lambda entry: entry[0])
        self.time_compression = 1.0
        self.axis_state = IDLE
        self.active_errors = 0
        self.disarm_reason = 0
        self.control_mode = TORQUE_CONTROL
        self.input_mode = PASSTHROUGH
        self.input_torque = 0.0
        self.input_vel_rad_s = 0.0
        self._vel_setpoint = 0.0       # VEL_RAMP: ramps to input_vel_rad_s at vel_ramp_rate
        self.inertia_kg_m2 = rig.plant.J_M + rig.plant.J_L      # known to the drive's speed loop (tuning)
        self.vel_limit_rad_s = self.settings.velocity_limit_rad_s
        self.current_limit_A = rig.current_limit_A
        self.omega_1 = self.phi_1 = self.T_el = 0.0
        self.torque_ref = 0.0          # torque the plant follows [Nm]
        self.ticks = 0
        self.rock_log: list = []       # (sample number, rock name) at every change
        self.bus_error = None
        self.bus_lost = threading.Event()
        self._causes: set[str] = set()  # fault causes still present (block Clear_Errors)
        self._feedback_cut = False
        self._last_command_at: float | None = None  # watchdog feed (monotonic)
        self._commands: list[tuple[float, float]] = []  # (monotonic arrival, torque) during the current tick
        self._tick_started = time.monotonic()
        self._origin_pending = False   # the next closed-loop heartbeat numbers sample 1
        self._origin_tick: int | None = None
        self._run_start_sample: int | None = None
        self._first_command_pending = False
        self._on_engaged = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._notifier: can.Notifier | None = None
        self.stalls = EmulatorStalls()  # this emulator's own stalls, discounted from its watchdog
        self._thread = threading.Thread(target=self._run, name="odrive-tick", daemon=True)

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> EmulatedODrive:
        self._notifier = can.Notifier(self.bus, [self._on_message, BusErrorListener(self._on_bus_error)],
                                      timeout=0.1)
        with self._lock:
            self._apply_rock()
        self._thread.start()
        return self

    def close(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)
        close_bus(self.bus, self._notifier)
        self.plant.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # -- the contract of an emulated drive (hil.run, hil.campaign, emulate-drive) --------------------
    @property
    def state(self) -> str:
        return state_name(self.axis_state)

    @property
    def cycles(self) -> int:
        return self.ticks

    @property
    def torque_on(self) -> bool:
        """The motor is driven (closed loop)."""
        return self.axis_state == CLOSED_LOOP_CONTROL

    def sample_number(self) -> int | None:
        """The master's number of the sample sent at the current tick (None before the first origin)."""
        return None if self._origin_tick is None else self.ticks - self._origin_tick + 1

    def rock_at_sample(self, sample: int) -> str:
        """Name of the rock the plant step ending at sample ``sample`` ran with."""
        name = NO_CONTACT.name
        for s, n in self.rock_log:
            if s > sample:
                break
            name = n
        return name

    def on_sample_engaged(self, callback) -> None:
        """``callback(engaged)`` on an RxSdo write of the profile's ``sample_lift_endpoint``, called
        between two plant steps."""
        self._on_engaged = callback

    def between_steps(self, change) -> None:
        with self._lock:
            change()

    # -- test hooks ---------------------------------------------------------------------------
    def inject_fault(self, reason: str = "injected fault"):
        """Disarm with SYSTEM_LEVEL at the next tick; the cause stays until ``clear_fault_cause()``."""
        with self._lock:
            self._causes.add("injected")

    def clear_fault_cause(self):
        with self._lock:
            self._causes.discard("injected")

    def cut_feedback(self, cut: bool = True):
        """Stop (or resume) the cyclic encoder and Iq messages; heartbeats go on."""
        self._feedback_cut = cut

    # -- bus ----------------------------------------------------------------------------------
    def _send(self, cmd_id: int, data: bytes):
        if self.bus_lost.is_set():
            return
        try:
            self.bus.send(can.Message(arbitration_id=can_id(self.node_id, cmd_id), data=data, is_extended_id=False))
        except (can.CanError, OSError) as exc:
            self._on_bus_error(exc)

    def _on_bus_error(self, exc):
        if not self.bus_lost.is_set():
            self.bus_error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        self.bus_lost.set()          # the axis keeps running: its watchdog idles the motor

    def _on_message(self, msg: can.Message):
        if msg.is_extended_id or msg.is_error_frame:
            return
        node, cmd = split_id(msg.arbitration_id)
        if node != self.node_id:
            return
        now = time.monotonic()
        with self._lock:
            if msg.is_remote_frame:
                self._answer_request(cmd)
                return
            self._last_command_at = now          # every command to the axis feeds the watchdog
            data = bytes(msg.data)
            if cmd == SET_INPUT_TORQUE and len(data) >= 4:
                torque = struct.unpack("<f", data[:4])[0]
                if math.isfinite(torque):
                    self.input_torque = torque
                    self._commands.append((now, torque))
                    current_sample = self.sample_number()            # None before the origin tick
                    if self._first_command_pending and current_sample is not None:
                        self._first_command_pending = False
                        self._run_start_sample = current_sample - 1   # it answers the sample before
            elif cmd == SET_AXIS_STATE and len(data) >= 4:
                requested = unpack_u32s(data, 1)[0]
                if requested == CLOSED_LOOP_CONTROL and not self.active_errors:
                    self.axis_state = CLOSED_LOOP_CONTROL
                    self._origin_pending = True
                    self._first_command_pending = True
                    self._run_start_sample = None
                elif requested == IDLE:
                    self._idle()
            elif cmd == SET_CONTROLLER_MODE and len(data) >= 8:
                mode = unpack_u32s(data, 2)
                if mode[0] == VELOCITY_CONTROL and self.control_mode != VELOCITY_CONTROL:
                    self._vel_setpoint = self.omega_1        # bumpless: the ramp starts at the present speed
                self.control_mode, self.input_mode = mode
            elif cmd == SET_INPUT_VEL and len(data) >= 4:
                vel_turn_s = struct.unpack("<f", data[:4])[0]
                if math.isfinite(vel_turn_s):
                    self.input_vel_rad_s = vel_turn_s * TURN_RAD
            elif cmd == SET_LIMITS and len(data) >= 8:
                vel_turns, current = unpack_floats(data)
                if math.isfinite(vel_turns) and vel_turns > 0:
                    self.vel_limit_rad_s = vel_turns * TURN_RAD
                if math.isfinite(current) and current > 0:
                    self.current_limit_A = min(current, self.rig.current_limit_A)   # the hardware's own limit
            elif cmd == ESTOP:
                self._disarm(ESTOP_REQUESTED)
            elif cmd == CLEAR_ERRORS:
                if not self._causes:
                    self.active_errors = 0
                    self.disarm_reason = 0
            elif cmd == RX_SDO and len(data) == 8:
                opcode, endpoint, value = unpack_rx_sdo(data)
                lift = self.settings.sample_lift_endpoint
                if lift and endpoint == lift:
                    if opcode == 1:
                        self._engaged = bool(value)
                        if self._on_engaged is not None:
                            self._on_engaged(bool(value))
                    self._send(TX_SDO, pack_tx_sdo(endpoint, int(getattr(self, "_engaged", True))))

    def _answer_request(self, cmd: int):
        if cmd == GET_ERROR:
            self._send(GET_ERROR, pack_u32s(self.active_errors, self.disarm_reason))
        elif cmd == GET_ENCODER_ESTIMATES:
            self._send(GET_ENCODER_ESTIMATES, pack_floats(self.phi_1 / TURN_RAD, self.omega_1 / TURN_RAD))
        elif cmd == GET_IQ:
            self._send(GET_IQ, pack_floats(self.torque_ref / self.k_t, self.T_el / self.k_t))
        elif cmd == HEARTBEAT:
            self._send(HEARTBEAT, pack_heartbeat(self.active_errors, self.axis_state))

    # -- axis ---------------------------------------------------------------------------------
    def _idle(self):
        self.axis_state = IDLE
        self.torque_ref = 0.0
        self._commands.clear()

    def _disarm(self, error_bit: int):
        self.active_errors |= error_bit
        self.disarm_reason = error_bit
        self._idle()

    def _limited(self, torque: float) -> float:
        limit = self.current_limit_A * self.k_t
        torque = max(-limit, min(limit, torque))
        if abs(self.omega_1) > self.vel_limit_rad_s and torque * self.omega_1 > 0:
            torque = 0.0                 # torque-mode velocity limit: no torque further beyond it
        return torque

    def _velocity_loop_torque(self) -> float:
        """VELOCITY_CONTROL with VEL_RAMP: the setpoint ramps to the input speed at ``vel_ramp_rate``;
        torque = J * ramp acceleration + K (setpoint - speed predicted over the converter lag), clamped."""
        h, tau = self.rig.period_s, self.rig.plant.tau_pc
        rate = self.settings.vel_ramp_rate_rad_s2
        step = rate * h
        error = self.input_vel_rad_s - self._vel_setpoint
        accel = 0.0 if abs(error) <= step else math.copysign(rate, error)
        self._vel_setpoint = self.input_vel_rad_s if abs(error) <= step else self._vel_setpoint + accel * h
        predicted = self.omega_1 + self.T_el * tau / self.inertia_kg_m2 * (1.0 - math.exp(-h / tau))
        gain = SPEED_LOOP_GAIN * self.inertia_kg_m2 / h
        return self._limited(self.inertia_kg_m2 * accel + gain * (self._vel_setpoint - predicted))

    def _follows_input(self) -> bool:
        return (self.axis_state == CLOSED_LOOP_CONTROL and self.control_mode == TORQUE_CONTROL
                and self.input_mode == PASSTHROUGH)

    def _apply_rock(self):
        rock = NO_CONTACT
        sample = self.sample_number()
        if self._run_start_sample is not None and sample is not None:
            tau = (sample - 1 - self._run_start_sample) * self.rig.period_s   # run time of the step ending now
            for t_start, r in self.rock_schedule:
                if tau + 1e-9 >= t_start:
                    rock = r
        if rock is not getattr(self.plant, "rock", None):
            self.plant.set_rock(rock)
            self.rock_log.append((sample if sample is not None else 0, rock.name))

    def _step_plant(self, h: float, wall_h: float):
        """One period; a command of this tick acts from its arrival (on the SPLIT_GRID_S grid)."""
        commands, self._commands = self._commands, []
        segments, t = [], 0.0
        for arrival, torque in commands:
            offset = min(h, max(0.0, (arrival - self._tick_started) / wall_h * h))
            offset = round(offset / SPLIT_GRID_S) * SPLIT_GRID_S
            if offset > t:
                segments.append((self.torque_ref, offset - t))
                t = offset
            if self._follows_input():
                self.torque_ref = self._limited(torque)
        if h - t > 1e-12:
            segments.append((self.torque_ref, h - t))
        for torque, dt in segments:
            self.omega_1, self.T_el, self.phi_1 = self.plant.step(torque, dt)

    def _tick(self, now: float, wall_h: float):
        s, h = self.settings, self.rig.period_s
        self.ticks += 1
        heartbeat_due = self.ticks % max(1, round(s.heartbeat_rate_ms / s.encoder_rate_ms)) == 0
        if self._origin_pending and heartbeat_due and self.axis_state == CLOSED_LOOP_CONTROL:
            self._origin_pending = False
            self._origin_tick = self.ticks
        self._apply_rock()
        if self.axis_state == CLOSED_LOOP_CONTROL and self.control_mode == VELOCITY_CONTROL \
                and self.input_mode == VEL_RAMP:
            self.torque_ref = self._velocity_loop_torque()
        elif not self._follows_input():
            self.torque_ref = 0.0
        self._step_plant(h, wall_h)
        self._tick_started = now
        if self.axis_state == CLOSED_LOOP_CONTROL:
            if self._follows_input():
                self.torque_ref = self._limited(self.torque_ref)
            if "injected" in self._causes:
                self._disarm(SYSTEM_LEVEL)
            elif abs(self.omega_1) > s.vel_limit_tolerance * self.vel_limit_rad_s:
                self._disarm(VELOCITY_LIMIT_VIOLATION)
            elif self._last_command_at is not None and now - self._last_command_at > s.watchdog_timeout_s:
                # wall-clock, also under time compression (as the real ODrive's, and as the emulated CiA 402
                # drive's heartbeat consumer): what it detects is a master that stopped sending, and the
                # master's stalls (a garbage collection, the host) last as long in wall time whatever the
                # compression; divided by it, a compressed campaign faulted on a stall the rig would ride
                # out. A silent master still idles the motor, after watchdog_timeout_s of wall time
                # (compression times as much plant time). docs/hil.md, "ODrive CAN Simple".
                self._disarm(WATCHDOG_TIMER_EXPIRED)
        if heartbeat_due:
            self._send(HEARTBEAT, pack_heartbeat(self.active_errors, self.axis_state))
        if not self._feedback_cut:
            self._send(GET_ENCODER_ESTIMATES, pack_floats(self.phi_1 / TURN_RAD, self.omega_1 / TURN_RAD))
            self._send(GET_IQ, pack_floats(self.torque_ref / self.k_t, self.T_el / self.k_t))

    def _run(self):
        deadline = time.monotonic()
        while True:
            wall_h = self.rig.period_s / self.time_compression
            deadline = max(deadline + wall_h, time.monotonic())     # after a host pause: one late tick, no burst
            if self._stop.wait(max(0.0, deadline - time.monotonic())):
                return
            with self._lock:
                now = time.monotonic()
                if stall_s := self.stalls.passed(now, wall_h):
                    # the commands of a stall of this process are late or still queued: the watchdog
                    # judges the master over the emulator's own running time (EmulatorStalls)
                    self._last_command_at = self.stalls.moved_on(self._last_command_at, stall_s, now)
                self._tick(now, wall_h)
