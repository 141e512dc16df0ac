"""An emulated CiA 402 rig drive: a canopen ``LocalNode`` (EDS in hil/eds/) running a plant on SYNC.

The drive cycle. On every SYNC the drive (1) advances the plant by one period with the torque it
held since the last SYNC, (2) applies the newest RPDO (controlword, target torque) to its 402 state
machine (RPDO1 is synchronous, transmission type 1: CiA 301 actuates it at the next SYNC), (3) sends
TPDO1/TPDO2 with the sample at this SYNC. So a command sent between SYNC k and k+1 acts from SYNC
k+1, like a real drive in cyclic synchronous torque mode. The plant time advances by the nominal
period per SYNC (it is SYNC-clocked: a late SYNC stretches wall time, not plant time). Without SYNC
the drive's own 10 ms clock evaluates SDO-written controlwords, and once SYNC is declared lost
(0x2000 SYNC timeout) it also steps the plant while the power stage is on, so a lost master's rotor
keeps turning until the drive's own reaction has stopped it.

The rock schedule runs on the *run clock*: 0 at the master's first control cycle, i.e. the SYNC after
the one at which the drive entered OPERATION ENABLED (restarted at every enable), one period per SYNC;
before that the bit is off bottom. A layer starting at run time t_s acts from the plant step
[t_s, t_s + h] on, as in the offline master. ``rock_log`` records (SYNC number, rock name) at every
change, so a run can name the rock behind each sample (``rock_at_sync``).

CiA 301: the drive runs its own NMT slave (INITIALISING -> boot-up -> PRE-OPERATIONAL, OPERATIONAL,
STOPPED; reset node / reset communication return the objects to their power-on values and send a
new boot-up), heartbeat producer from 0x1017 and consumer from 0x1016, PDOs only in OPERATIONAL, SDO
in PRE-OPERATIONAL and OPERATIONAL, error register 0x1001 and EMCY (0x0000 "error reset" on fault
reset). CiA 402: every transition of the device state machine, quick stop 0x605A and fault reaction
0x605E with a speed-controlled ramp to standstill (0x6085 quick-stop deceleration, or at max
torque), abort connection option 0x6007 on a lost master heartbeat, lost SYNC or NMT leaving
OPERATIONAL while enabled. See the conformance table in docs/hil.md.

The drive keeps its own hard limits whatever the master sends: current limit (and with it the
torque), max torque 0x6072, a speed limit fault, the connection supervision above. Faults
(``inject_fault``) and a cut of its feedback (``cut_feedback``) can be injected for tests.
"""

from __future__ import annotations

import math
import threading
import time

import can
import canopen
from canopen.profiles.p402 import OperationMode, State402
from canopen.sdo.exceptions import SdoAbortedError

from bench.errors import ScenarioError
from bench.model.rig import RigProfile
from bench.model.rocks import NO_CONTACT, load_database

from .bus import BusErrorListener
from .cia402 import VELOCITY_ESTIMATES
from .clock import EmulatorStalls
from .emulator_plant import make_plant
from .errors import BusError

CST = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE

# Statusword per state: canopen's CiA 402 bit patterns (bits 0-3, 5, 6) plus bit 4 "voltage
# enabled" (power stage on) and bit 9 "remote" (controlled over the bus).
SW_VOLTAGE_ENABLED = 0x0010
SW_REMOTE = 0x0200
_POWERED = ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "QUICK STOP ACTIVE")
_TORQUE_ON = ("OPERATION ENABLED", "QUICK STOP ACTIVE", "FAULT REACTION ACTIVE")    # the motor is driven
STATUSWORD = {state: bits | SW_REMOTE | (SW_VOLTAGE_ENABLED if state in _POWERED else 0)
              for state, (_mask, bits) in State402.SW_MASK.items()}

# CiA 402 controlword commands (mask, value); canopen's State402 gives the codes a master sends,
# not the masks a device decodes with, so these are the standard's bit patterns.
CW_FAULT_RESET = 0x0080
_COMMANDS = (("DISABLE VOLTAGE", 0x82, 0x00), ("QUICK STOP", 0x86, 0x02), ("SHUTDOWN", 0x87, 0x06),
             ("SWITCH ON", 0x8F, 0x07), ("ENABLE OPERATION", 0x8F, 0x0F))
# (state, command) -> next state, numbered as the transitions in CiA 402 (IEC 61800-7-201) fig. 4
_TRANSITIONS: dict[tuple[str, str | None], str] = {   # no command (None) is no key: the state stays
    ("SWITCH ON DISABLED", "SHUTDOWN"): "READY TO SWITCH ON",            # 2
    ("READY TO SWITCH ON", "SWITCH ON"): "SWITCHED ON",                  # 3
    ("READY TO SWITCH ON", "ENABLE OPERATION"): "OPERATION ENABLED",     # 3 + 4 (switch on + enable)
    ("SWITCHED ON", "ENABLE OPERATION"): "OPERATION ENABLED",            # 4
    ("OPERATION ENABLED", "SWITCH ON"): "SWITCHED ON",                   # 5 (disable operation)
    ("SWITCHED ON", "SHUTDOWN"): "READY TO SWITCH ON",                   # 6
    ("READY TO SWITCH ON", "DISABLE VOLTAGE"): "SWITCH ON DISABLED",     # 7
    ("READY TO SWITCH ON", "QUICK STOP"): "SWITCH ON DISABLED",          # 7
    ("OPERATION ENABLED", "SHUTDOWN"): "READY TO SWITCH ON",             # 8
    ("OPERATION ENABLED", "DISABLE VOLTAGE"): "SWITCH ON DISABLED",      # 9
    ("SWITCHED ON", "DISABLE VOLTAGE"): "SWITCH ON DISABLED",            # 10
    ("SWITCHED ON", "QUICK STOP"): "SWITCH ON DISABLED",                 # 10
    ("OPERATION ENABLED", "QUICK STOP"): "QUICK STOP ACTIVE",            # 11
    ("QUICK STOP ACTIVE", "DISABLE VOLTAGE"): "SWITCH ON DISABLED",      # 12
    ("QUICK STOP ACTIVE", "ENABLE OPERATION"): "OPERATION ENABLED",      # 16 (options 5-8 only)
}

# Option codes this drive implements; others are refused with SDO abort 0x06090030.
# 0x605A quick stop: 0 disable drive function, 2 / 6 quick-stop ramp (0x6085), 3 / 7 ramp at max
# torque ("current limit"); 0-4 end in SWITCH ON DISABLED, 5-8 stay in QUICK STOP ACTIVE.
QUICK_STOP_OPTIONS = {0: "coast", 2: "ramp", 3: "limit", 6: "ramp", 7: "limit"}
# 0x605E fault reaction: 0 disable drive function, 2 quick-stop ramp, 3 ramp at max torque.
FAULT_REACTION_OPTIONS = {0: "coast", 2: "ramp", 3: "limit"}
# 0x6007 abort connection: 1 fault signal, 2 disable voltage, 3 quick stop (0 "no action" is
# refused: this drive always stops the motor when it loses its master).
ABORT_CONNECTION_OPTIONS = (1, 2, 3)

EMCY_ERROR_RESET = 0x0000
EMCY_GENERIC = 0x1000
EMCY_COMMUNICATION = 0x8100     # SYNC lost, NMT left OPERATIONAL while enabled, CAN bus lost
EMCY_HEARTBEAT = 0x8130
EMCY_SPEED = 0x8400

SDO_ABORT_VALUE_RANGE = 0x06090030
SDO_ABORT_VALUE_TOO_HIGH = 0x06090031
SDO_ABORT_VALUE_TOO_LOW = 0x06090032

NMT_STATE_CODES = {"INITIALISING": 0x00, "STOPPED": 0x04, "OPERATIONAL": 0x05, "PRE-OPERATIONAL": 0x7F}
STANDSTILL_RAD_S = 0.02         # |omega_1| below this ends a quick stop / fault reaction ramp
SPEED_LOOP_GAIN = 0.5           # quick stop / fault reaction speed loop: K = 0.5 J / h


def error_register_for(code: int) -> int:
    """0x1001 error register (CiA 301) for an EMCY error code: bit 0 generic plus the class bit."""
    register = 0x01
    if 0x2000 <= code < 0x3000:
        register |= 0x02                    # current
    elif 0x3000 <= code < 0x4000:
        register |= 0x04                    # voltage
    elif 0x4000 <= code < 0x5000:
        register |= 0x08                    # temperature
    elif 0x8100 <= code < 0x8200:
        register |= 0x10                    # communication
    return register


def command_of(controlword: int) -> str | None:
    """The CiA 402 device-control command a controlword encodes (None: no command, e.g. fault reset)."""
    for name, mask, value in _COMMANDS:
        if controlword & mask == value:
            return name
    return None


def next_state(state: str, controlword: int, previous_controlword: int, fault_active: bool,
               quick_stop_option: int = 6, enable_allowed: bool = True) -> str:
    """The CiA 402 device state machine: the state after ``controlword`` arrives in ``state``.

    Only the transitions a controlword triggers; the automatic ones (0, 1, 13, 14 and 12 at the
    end of a quick stop with option 0-4) are the drive's. ``enable_allowed`` False (NMT not
    OPERATIONAL) refuses the transitions into OPERATION ENABLED.
    """
    if state == "FAULT":
        rising_reset = controlword & CW_FAULT_RESET and not previous_controlword & CW_FAULT_RESET
        return "SWITCH ON DISABLED" if rising_reset and not fault_active else "FAULT"   # 15
    if state == "FAULT REACTION ACTIVE":
        return state
    if state == "NOT READY TO SWITCH ON":
        return "SWITCH ON DISABLED"                                                      # 1
    target = _TRANSITIONS.get((state, command_of(controlword)), state)
    if target == "OPERATION ENABLED" and state != target:
        if not enable_allowed or (state == "QUICK STOP ACTIVE" and quick_stop_option < 5):
            return state
    return target


class EmulatedDrive:
    """The rig drive as a CANopen slave on ``bus``; ``start()`` connects (power on), ``close()`` leaves.

    Parameters
    ----------
    bus : can.BusABC
        The bus the drive is a node on (it owns it from ``start()`` on).
    rig : RigProfile
        Node id, EDS, motor data, limits and period of the drive.
    plant : optional
        ``step(T_ref, dt) -> (omega_1, T_el, phi_1)``; default the rig's plant (``make_plant``).
    rock_schedule : sequence of (run time [s], Rock)
        Rock contact over the run clock.
    velocity_estimate : {"plant", "position-difference"}, optional
        What velocity actual 0x606C reports (``hil.cia402.VELOCITY_ESTIMATES``); default the profile's
        ``[drive] velocity_estimate``, so ``drillbench emulate-drive``, ``hil`` and ``campaign`` measure what
        the profile says the rig measures.
    """

    def __init__(self, bus, rig: RigProfile, plant=None, rock_schedule=((0.0, NO_CONTACT),),
                 velocity_estimate: str | None = None):
        if velocity_estimate is None:
            velocity_estimate = getattr(rig.drive, "velocity_estimate", "plant")
        if velocity_estimate not in VELOCITY_ESTIMATES:
            raise ScenarioError(f"emulated drive: velocity_estimate must be one of {', '.join(VELOCITY_ESTIMATES)}, "
                                f"got {velocity_estimate!r}")
        self.velocity_estimate = velocity_estimate
        self.rig = rig
        self.k_t = rig.torque_constant_Nm_per_A
        self.inertia_kg_m2 = rig.plant.J_M + rig.plant.J_L     # known to the drive's speed loop (tuning)
        self.plant = plant if plant is not None else make_plant(rig.plant, NO_CONTACT)
        self.rock_schedule = sorted(rock_schedule, key=lambda entry: entry[0])
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.1      # receive timeout: close() waits for it (canopen: 1 s)
        self.node = canopen.LocalNode(rig.drive.node_id, canopen.import_od(str(rig.drive.eds_path), rig.drive.node_id))
        # this drive runs NMT and the heartbeat producer itself (gated by its NMT state, no send
        # threads of canopen's NmtSlave that would die with a traceback when the bus goes)
        self.node.nmt.start_heartbeat = lambda heartbeat_time_ms: None  # type: ignore[method-assign]  # disabled
        self.node.nmt.stop_heartbeat = lambda: None  # type: ignore[method-assign]  # (see above)
        self.node.add_write_callback(self._on_sdo_write)
        self.node.add_read_callback(self._on_sdo_read)
        self.nmt_state = "INITIALISING"
        self.t = 0.0
        self.syncs = 0
        self.rock_log: list = []       # (SYNC number, rock name) at every change of the rock
        self.omega_1 = self.phi_1 = self.T_el = 0.0
        self.velocity_actual = 0.0     # rad/s: what 0x606C reports (see ``velocity_estimate``)
        self._position_counts = 0      # 0x6064 at the last cycle, for the differenced velocity
        self.bus_error = None          # why the bus was lost (None while it works)
        self._feedback_cut = False
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self.bus_lost = threading.Event()
        self._consumer_id: int | None = None
        self._od_cache: dict = {}      # (index, subindex) -> value; kept current by the write callback
        self._reset_application()
        self.stalls = EmulatorStalls()  # this emulator's own stalls, discounted from its master watches
        self._supervisor = threading.Thread(target=self._supervise, name="drive-supervisor", daemon=True)

    # -- object dictionary parameters ---------------------------------------------------------
    def _od(self, index: int, subindex: int = 0):
        """A parameter's value from the object dictionary, cached (an SDO read per use would cost a bus round trip)."""
        key = (index, subindex)
        try:
            return self._od_cache[key]
        except KeyError:
            obj = self.node.object_dictionary[index]
            obj = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[subindex]
            value = obj.decode_raw(self.node.get_data(index, subindex))
            self._od_cache[key] = value
            return value

    # -- power-on values ----------------------------------------------------------------------
    def _reset_application(self):
        """The 402 application as after power on (NMT reset node)."""
        self.fault_reason = None
        self.error_code = 0
        self.error_register = 0
        self._fault_pending = None
        self._causes = {}               # fault causes still present (name -> True): blocks fault reset
        self._controlword = 0           # 0x6040 as the state machine sees it
        self._target_torque = 0         # 0x6071 [per mille]
        self._rpdo_buffer = None        # newest RPDO1 (controlword, target), actuated at the next SYNC
        self._previous_cw = 0
        self._run_start_sync = None     # SYNC at which OPERATION ENABLED was entered (run clock origin)
        self._reaction = None           # ("coast" | "ramp" | "limit", deceleration [rad/s^2]) of QSA / FRA
        self._speed_ref = 0.0
        self.torque_ref = 0.0          # torque the plant follows until the next drive cycle [Nm]
        self.state = "SWITCH ON DISABLED"      # transitions 0 + 1 (no self test to wait for)

    def _reset_communication(self):
        """NMT reset communication: the communication objects 0x1000-0x1FFF back to power-on values."""
        for index in [i for i in self.node.data_store if 0x1000 <= i < 0x2000]:
            del self.node.data_store[index]
        self._od_cache.clear()
        self._configure_consumer(self._od(0x1016, 1))
        self._last_sync_at = None
        self._next_heartbeat_at = 0.0
        # boot-up (CiA 301: the heartbeat protocol's state 0x00), then PRE-OPERATIONAL
        self.nmt_state = "INITIALISING"
        self._send(0x700 + self.node.id, [NMT_STATE_CODES["INITIALISING"]])
        self.nmt_state = "PRE-OPERATIONAL"

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> EmulatedDrive:
        """Power on: connect, boot-up message, PRE-OPERATIONAL, heartbeat; returns self."""
        self.network.connect()
        self.network.add_node(self.node)
        # NMT and SDO through this drive's NMT state (canopen's LocalNode serves them in any state)
        self.network.unsubscribe(0, self.node.nmt.on_command)
        self.network.subscribe(0, self._on_nmt)
        self.network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        self.network.subscribe(self.node.sdo.rx_cobid, self._on_sdo_request)
        assert self.network.notifier is not None   # connect() started it
        self.network.notifier.add_listener(BusErrorListener(self._on_bus_error))
        self.node.tpdo.read(from_od=True)
        self.node.rpdo.read(from_od=True)
        self.node.rpdo[1].add_callback(self._on_rpdo1)
        self.network.subscribe(0x80, self._on_sync)
        with self._lock:
            self._apply_rock()
            self._reset_communication()
        self._supervisor.start()
        return self

    def close(self):
        self._stop.set()
        if self._supervisor.is_alive():
            self._supervisor.join(1.0)
        self.network.unsubscribe(0x80, self._on_sync)
        if self.bus_lost.is_set() and self.network.notifier is not None:
            self.network.notifier.stop(self.network.NOTIFIER_SHUTDOWN_TIMEOUT)
            self.network.notifier.exception = None      # handled (bus_error); canopen would log and re-raise it
        try:
            self.network.disconnect()
        except (can.CanError, OSError):
            pass
        self.plant.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # -- test hooks ---------------------------------------------------------------------------
    def inject_fault(self, reason: str = "injected fault", code: int = EMCY_GENERIC):
        """Go to FAULT at the next drive cycle (as an internal drive error would); the cause stays
        present until ``clear_fault_cause()``."""
        with self._lock:
            self._fault_pending = (reason, code)
            self._causes["injected"] = True

    def clear_fault_cause(self):
        with self._lock:
            self._causes.pop("injected", None)

    def cut_feedback(self, cut: bool = True):
        """Stop (or resume) sending TPDOs; SYNC handling and heartbeat go on."""
        self._feedback_cut = cut

    # -- sending ------------------------------------------------------------------------------
    def _emcy(self, code: int):
        """An EMCY frame (CiA 301): error code, the error register 0x1001, 5 manufacturer bytes (zero)."""
        self._send(0x80 + self.rig.drive.node_id, code.to_bytes(2, "little") + bytes([self.error_register]) + bytes(5))

    def _send(self, can_id, data):
        if self.bus_lost.is_set():
            return
        # straight to the bus: canopen's send_message first re-raises (and logs) any old receive error
        msg = can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False)
        try:
            with self.network.send_lock:
                self.network.bus.send(msg)
        except (can.CanError, OSError) as exc:
            self._on_bus_error(exc)

    def _on_bus_error(self, exc):
        first = not self.bus_lost.is_set()
        self.bus_lost.set()
        if first:
            self.bus_error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            with self._lock:
                self._raise_fault(f"CAN bus lost: {self.bus_error}", EMCY_COMMUNICATION)

    # -- NMT (CiA 301) ------------------------------------------------------------------------
    def _on_nmt(self, can_id, data, timestamp):
        if len(data) < 2 or data[1] not in (0, self.node.id):
            return
        command = data[0]
        with self._lock:
            if command == 0x01:
                self.nmt_state = "OPERATIONAL"
            elif command in (0x02, 0x80):
                self._leave_operational()
                self.nmt_state = "STOPPED" if command == 0x02 else "PRE-OPERATIONAL"
            elif command == 0x81:                     # reset node: the whole device as after power on
                self.node.data_store.clear()
                self._od_cache.clear()
                self._reset_application()
                self._reset_communication()
            elif command == 0x82:                     # reset communication: the 402 application stays
                self._leave_operational()
                self._reset_communication()

    def _leave_operational(self):
        self._rpdo_buffer = None
        if self.nmt_state == "OPERATIONAL" and self.state == "OPERATION ENABLED":
            self._abort_connection("NMT left OPERATIONAL while enabled", EMCY_COMMUNICATION)

    def _on_sdo_request(self, can_id, data, timestamp):
        if self.nmt_state in ("PRE-OPERATIONAL", "OPERATIONAL"):     # no SDO in STOPPED
            self.node.sdo.on_request(can_id, data, timestamp)

    # -- heartbeat consumer (0x1016) ----------------------------------------------------------
    def _configure_consumer(self, entry: int):
        node_id = (entry >> 16) & 0x7F
        if self._consumer_id is not None:
            self.network.unsubscribe(0x700 + self._consumer_id, self._on_master_heartbeat)
            self._consumer_id = None
        if node_id:
            self.network.subscribe(0x700 + node_id, self._on_master_heartbeat)
            self._consumer_id = node_id
        self._consumer_timeout_s = (entry & 0xFFFF) / 1000.0
        self._master_heartbeat_at = None   # monitoring starts with the first heartbeat received
        self._causes.pop("heartbeat", None)

    def _on_master_heartbeat(self, can_id, data, timestamp):
        self._master_heartbeat_at = time.monotonic()
        self._causes.pop("heartbeat", None)

    # -- connection loss and faults -----------------------------------------------------------
    def _abort_connection(self, reason: str, code: int):
        """CiA 402 0x6007 abort connection option: what a lost master does to an enabled drive."""
        option = self._od(0x6007)
        if option == 2:
            self.state = "SWITCH ON DISABLED"
            self.torque_ref = 0.0
        elif option == 3:
            self._enter_reaction("QUICK STOP ACTIVE")
        else:
            self._raise_fault(reason, code)

    def _raise_fault(self, reason: str, code: int):
        if self.state in ("FAULT REACTION ACTIVE", "FAULT"):
            return                                # the first fault stays latched
        self.fault_reason = reason
        self.error_code = code
        self.error_register = error_register_for(code)
        self._enter_reaction("FAULT REACTION ACTIVE")
        self._emcy(code)

    def _enter_reaction(self, state: str):
        """Quick stop (0x605A) or fault reaction (0x605E): start the ramp from the present speed."""
        powered = self.state in ("OPERATION ENABLED", "QUICK STOP ACTIVE")
        if state == "QUICK STOP ACTIVE":
            kind = QUICK_STOP_OPTIONS[self._od(0x605A)]
        else:
            kind = FAULT_REACTION_OPTIONS[self._od(0x605E)] if powered else "coast"
        deceleration = self._od(0x6085) * self.rig.drive.velocity_unit_rad_s if kind == "ramp" else math.inf
        self._reaction = (kind, deceleration)
        self._reaction_entered = True
        self._speed_ref = self.omega_1
        self.state = state

    def _reaction_torque(self) -> tuple[float, bool]:
        """Torque [Nm] of the ramp to standstill this cycle, and whether standstill is reached.

        The drive's speed loop (it knows the inertia and its converter lag tau_pc from tuning): the
        speed reference ramps to 0 at the deceleration (at once for "limit"); torque = J a
        (feed-forward of the ramp) + K (reference - predicted speed), K = 0.5 J / h, where the
        predicted speed adds what the torque still in the lag will do over the next period;
        clamped to max torque / current limit.
        """
        kind, deceleration = self._reaction
        if kind == "coast":
            return 0.0, True
        h, tau = self.rig.period_s, self.rig.plant.tau_pc
        step = deceleration * h
        self._speed_ref = 0.0 if abs(self._speed_ref) <= step else self._speed_ref - math.copysign(step, self._speed_ref)
        feedforward = -math.copysign(self.inertia_kg_m2 * deceleration, self._speed_ref) \
            if self._speed_ref and math.isfinite(deceleration) else 0.0
        predicted = self.omega_1 + self.T_el * tau / self.inertia_kg_m2 * (1.0 - math.exp(-h / tau))
        gain = SPEED_LOOP_GAIN * self.inertia_kg_m2 / h
        torque = self._limit_Nm(feedforward + gain * (self._speed_ref - predicted))
        # standstill: also the speed the torque still in the lag would add once cut
        coast_speed = self.omega_1 + self.T_el * tau / self.inertia_kg_m2
        return torque, self._speed_ref == 0.0 and max(abs(self.omega_1), abs(coast_speed)) < STANDSTILL_RAD_S

    # -- drive cycle --------------------------------------------------------------------------
    def _on_rpdo1(self, pdo):
        if self.nmt_state == "OPERATIONAL":          # CiA 301: no PDO outside OPERATIONAL
            self._rpdo_buffer = (pdo[0x6040].raw, pdo[0x6071].raw)

    def _on_sync(self, can_id, data, timestamp):
        with self._lock:
            # SYNC is also the emulation's clock: the plant steps in every NMT state
            self._last_sync_at = time.monotonic()
            self._causes.pop("sync", None)
            if self._rpdo_buffer is not None:
                self._controlword, self._target_torque = self._rpdo_buffer
                self._rpdo_buffer = None
            self.syncs += 1
            self._cycle(step_plant=True, publish=self.nmt_state == "OPERATIONAL")

    def _cycle(self, step_plant: bool, publish: bool):
        if step_plant:
            self.t += self.rig.period_s
            self._apply_rock()
            self.omega_1, self.T_el, self.phi_1 = self.plant.step(self.torque_ref, self.rig.period_s)
            counts = round(self.phi_1 / self.rig.drive.position_unit_rad)
            if self.velocity_estimate == "position-difference":  # the drive's estimate from its encoder
                self.velocity_actual = ((counts - self._position_counts) * self.rig.drive.position_unit_rad
                                        / self.rig.period_s)
            else:
                self.velocity_actual = self.omega_1
            self._position_counts = counts
        if abs(self.omega_1) > self.rig.max_speed_rad_s:
            self._causes["speed"] = True
            self._raise_fault(f"speed {self.omega_1:.1f} rad/s above limit", EMCY_SPEED)
        else:
            self._causes.pop("speed", None)
        self._reaction_entered = False
        before = self.state
        self.state = next_state(self.state, self._controlword, self._previous_cw, bool(self._causes),
                                self._od(0x605A), enable_allowed=self.nmt_state == "OPERATIONAL")
        self._previous_cw = self._controlword
        if before == "FAULT" and self.state != "FAULT":
            self._fault_reset()
        if self.state == "QUICK STOP ACTIVE" and before != "QUICK STOP ACTIVE":
            self.state = before
            self._enter_reaction("QUICK STOP ACTIVE")
        if self.state == "OPERATION ENABLED" and before != "OPERATION ENABLED":
            self._run_start_sync = self.syncs
        if self._fault_pending is not None:
            self._raise_fault(*self._fault_pending)
            self._fault_pending = None
        if self.state in ("QUICK STOP ACTIVE", "FAULT REACTION ACTIVE"):
            if not step_plant:                  # the ramp runs on plant time: hold until it steps
                return
            torque, standstill = self._reaction_torque()
            if standstill and not self._reaction_entered:
                if self.state == "FAULT REACTION ACTIVE":
                    self.state, torque = "FAULT", 0.0                                    # 14
                elif self._od(0x605A) < 5:
                    self.state, torque = "SWITCH ON DISABLED", 0.0                       # 12
            self.torque_ref = torque
        elif self.state == "OPERATION ENABLED" and self._od(0x6060) == CST:
            self.torque_ref = self._limit_Nm(self._target_torque / 1000.0 * self.rig.rated_torque_Nm)
        else:
            self.torque_ref = 0.0
        if publish:
            self._publish()

    def _fault_reset(self):
        self.fault_reason = None
        self.error_code = 0
        self.error_register = 0
        self._reaction = None
        self._emcy(EMCY_ERROR_RESET)                        # error reset / no error (register now 0)

    def run_time(self) -> float | None:
        """Run-clock time [s] at which the plant step of the current SYNC starts (None before enable)."""
        if self._run_start_sync is None:
            return None
        return (self.syncs - self._run_start_sync - 2) * self.rig.period_s

    def _apply_rock(self):
        rock = NO_CONTACT
        tau = self.run_time()
        if tau is not None:
            for t_start, r in self.rock_schedule:
                if tau + 1e-9 >= t_start:
                    rock = r
        if rock is not getattr(self.plant, "rock", None):
            self.plant.set_rock(rock)
            self.rock_log.append((self.syncs, rock.name))

    def between_steps(self, change) -> None:
        """Call ``change()`` with the drive's lock held, i.e. between two plant steps and never during one
        (for an object-dictionary write that changes the plant, e.g. a campaign's sample lift)."""
        with self._lock:
            change()

    def on_sample_engaged(self, callback) -> None:
        """``callback(engaged: bool)`` on every SDO write of 0x2100 "sample engaged", called between two
        plant steps (the emulated sample lift of ``hil.emulated_rock``)."""
        from .cia402 import SAMPLE_ENGAGED_INDEX

        def on_write(index, subindex, od, data):
            if index == SAMPLE_ENGAGED_INDEX:
                engaged = od.decode_raw(data) != 0
                self.between_steps(lambda: callback(engaged))

        self.node.add_write_callback(on_write)

    @property
    def torque_on(self) -> bool:
        """The motor is driven (enabled, or ramping in a quick stop / fault reaction)."""
        return self.state in _TORQUE_ON

    @property
    def cycles(self) -> int:
        """Drive cycles run so far (SYNCs handled)."""
        return self.syncs

    def rock_at_sample(self, sample: int) -> str:
        """Name of the rock the plant step ending at sample ``sample`` (the master's cycle) ran with."""
        return self.rock_at_sync(sample)

    def rock_at_sync(self, sync: int) -> str:
        """Name of the rock the plant step ending at SYNC number ``sync`` ran with."""
        name = NO_CONTACT.name
        for s, n in self.rock_log:
            if s > sync:
                break
            name = n
        return name

    def _limit_Nm(self, torque: float) -> float:
        """Torque [Nm] inside max torque 0x6072 and the current limit (0x6073 and the rig's)."""
        max_torque = self._od(0x6072) / 1000.0 * self.rig.rated_torque_Nm
        max_current = min(self.rig.current_limit_A, self._od(0x6073) / 1000.0 * self.rig.rated_current_A)
        torque = max(-max_torque, min(max_torque, torque))
        current = max(-max_current, min(max_current, torque / self.k_t))
        return current * self.k_t

    # -- object dictionary: live values -------------------------------------------------------
    def _live_values(self) -> dict:
        rig = self.rig
        return {
            0x6040: self._controlword,
            0x6041: STATUSWORD[self.state],
            0x6071: self._target_torque,
            0x6077: _per_mille(self.T_el / rig.rated_torque_Nm),
            0x606C: _clamp_int(round(self.velocity_actual / rig.drive.velocity_unit_rad_s), 32),
            0x6078: _per_mille(self.T_el / self.k_t / rig.rated_current_A),
            0x6064: _clamp_int(round(self.phi_1 / rig.drive.position_unit_rad), 32),
            0x1001: self.error_register,
            0x603F: self.error_code,
        }

    def _on_sdo_read(self, index, subindex, od):
        if index == 0x6061:                 # mode display follows the mode at once (no mode switching delay)
            return self._od(0x6060)
        if index in (0x6040, 0x6041, 0x6071, 0x6077, 0x606C, 0x6078, 0x6064, 0x1001, 0x603F):
            return self._live_values()[index]
        return None

    def _on_sdo_write(self, index, subindex, od, data):
        value = od.decode_raw(data)
        if index == 0x6060 and value != CST:
            raise SdoAbortedError(SDO_ABORT_VALUE_RANGE)      # this drive does CST only
        if index == 0x6072 and value > 1000 * self.rig.current_limit_A / self.rig.rated_current_A:
            raise SdoAbortedError(SDO_ABORT_VALUE_TOO_HIGH)   # above the current limit
        if index == 0x605A and value not in QUICK_STOP_OPTIONS:
            raise SdoAbortedError(SDO_ABORT_VALUE_RANGE)
        if index == 0x605E and value not in FAULT_REACTION_OPTIONS:
            raise SdoAbortedError(SDO_ABORT_VALUE_RANGE)
        if index == 0x6007 and value not in ABORT_CONNECTION_OPTIONS:
            raise SdoAbortedError(SDO_ABORT_VALUE_RANGE)
        if index == 0x6085 and value == 0:
            raise SdoAbortedError(SDO_ABORT_VALUE_TOO_LOW)
        self._od_cache[(index, subindex)] = value     # accepted: the store follows this callback
        if index == 0x6040:                 # a controlword by SDO acts at the next drive cycle
            self._controlword = value
        elif index == 0x6071:
            self._target_torque = value
        elif index == 0x1016:
            with self._lock:
                self._configure_consumer(value)
        elif index == 0x1017:
            self._next_heartbeat_at = 0.0   # restart the producer with the new time

    # -- TPDOs --------------------------------------------------------------------------------
    def _publish(self):
        if self._feedback_cut:
            return
        live = self._live_values()
        tpdo1, tpdo2 = self.node.tpdo[1], self.node.tpdo[2]
        tpdo1[0x6041].raw = live[0x6041]
        tpdo1[0x6077].raw = live[0x6077]
        tpdo1[0x606C].raw = live[0x606C]
        tpdo2[0x6078].raw = live[0x6078]
        tpdo2[0x6061].raw = self._od(0x6060)
        tpdo2[0x6064].raw = live[0x6064]
        for tpdo in (tpdo1, tpdo2):
            self._send(tpdo.cob_id, tpdo.data)

    # -- supervisor: heartbeats, SYNC watch, the drive's own clock ---------------------------------
    def _supervise(self):
        period = self.rig.period_s
        deadline = time.monotonic()
        while not self._stop.wait(max(0.0, deadline - time.monotonic())):
            deadline = max(deadline + period, time.monotonic())
            try:
                with self._lock:
                    now = time.monotonic()
                    if stall_s := self.stalls.passed(now, period):
                        # the master's heartbeats and SYNCs of a stall of this process are late or still
                        # queued: the consumer and SYNC watches judge the master over the emulator's own
                        # running time (EmulatorStalls)
                        self._master_heartbeat_at = self.stalls.moved_on(self._master_heartbeat_at, stall_s, now)
                        self._last_sync_at = self.stalls.moved_on(self._last_sync_at, stall_s, now)
                    self._supervise_once(now)
            except (can.CanError, OSError) as exc:
                self._on_bus_error(exc)

    def _supervise_once(self, now: float):
        period = self.rig.period_s
        enabled = self.state in ("OPERATION ENABLED", "QUICK STOP ACTIVE")
        seen = self._master_heartbeat_at
        if self._consumer_timeout_s and seen is not None and now - seen > self._consumer_timeout_s \
                and "heartbeat" not in self._causes:
            self._causes["heartbeat"] = True
            if enabled:
                self._abort_connection("master heartbeat lost", EMCY_HEARTBEAT)
        sync_timeout_s = self._od(0x2000) / 1000.0
        since_sync = math.inf if self._last_sync_at is None else now - self._last_sync_at
        if sync_timeout_s and since_sync > sync_timeout_s and self._last_sync_at is not None \
                and "sync" not in self._causes and self.state == "OPERATION ENABLED":
            self._causes["sync"] = True
            self._abort_connection(f"SYNC lost (none for {since_sync * 1000:.0f} ms)", EMCY_COMMUNICATION)
        if since_sync > 2 * period:
            # no SYNC running: the drive's own clock applies SDO commands, and, once SYNC is
            # declared lost, runs the plant while the power stage is on (the rotor does not wait)
            lost = since_sync > sync_timeout_s if sync_timeout_s else False
            powered = self.state in _TORQUE_ON
            self._cycle(step_plant=(lost or self.bus_lost.is_set()) and powered, publish=False)
        heartbeat_s = self._od(0x1017) / 1000.0
        if heartbeat_s and now >= self._next_heartbeat_at:
            self._send(0x700 + self.rig.drive.node_id, [NMT_STATE_CODES[self.nmt_state]])
            self._next_heartbeat_at = max(self._next_heartbeat_at + heartbeat_s, now)


def serve(drive: EmulatedDrive, stop: threading.Event, duration_s: float | None = None,
          stop_timeout_s: float = 5.0) -> None:
    """Run ``drive`` until ``stop`` is set or ``duration_s`` passes.

    Parameters
    ----------
    drive : EmulatedDrive or another protocol's emulated drive
        A started drive (``bus_lost``, ``bus_error``, ``torque_on``, ``state``, ``omega_1``).
    stop : threading.Event
        Set to end (SIGTERM, Ctrl-C).
    duration_s : float, optional
        End after this many seconds.
    stop_timeout_s : float
        When the bus is lost: how long the drive may take to ramp the motor to standstill.

    Raises
    ------
    BusError
        The drive's bus died; raised after the drive has stopped the motor (or ``stop_timeout_s``).
    """
    end = None if duration_s is None else time.monotonic() + duration_s
    while not stop.is_set() and not drive.bus_lost.is_set():
        remaining = None if end is None else end - time.monotonic()
        if remaining is not None and remaining <= 0:
            return
        stop.wait(0.05 if remaining is None else min(0.05, remaining))
    if drive.bus_lost.is_set():
        deadline = time.monotonic() + stop_timeout_s
        while drive.torque_on and time.monotonic() < deadline:
            time.sleep(drive.rig.period_s)
        speed = abs(drive.omega_1)
        if drive.torque_on:
            raise BusError(f"CAN bus lost ({drive.bus_error}); the motor did not stop within {stop_timeout_s:g} s"
                           f" (still {speed:.2f} rad/s, state {drive.state})")
        raise BusError(f"CAN bus lost ({drive.bus_error}); the drive stopped the motor ({speed:.2f} rad/s,"
                       f" state {drive.state}); start emulate-drive again once the bus is back")


def _per_mille(x: float) -> int:
    return _clamp_int(round(1000.0 * x), 16)


def _clamp_int(value: int, bits: int) -> int:
    limit = 2 ** (bits - 1) - 1
    return max(-limit - 1, min(limit, int(value)))


def parse_rock_schedule(text: str):
    """``"0:none,20:granite,30:sandstone"`` -> [(0.0, NO_CONTACT), (20.0, Rock), ...] at rig scale.

    Parameters
    ----------
    text : str
        Comma-separated ``TIME:ROCK`` entries, run time [s] finite, >= 0 and increasing; ROCK a name in
        the rock database or ``none``.

    Returns
    -------
    list of (float, Rock)

    Raises
    ------
    ScenarioError
        A malformed entry, an unknown rock or times out of order, naming ``--rocks`` and the entry.
    """
    db = load_database()
    schedule: list = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        t_text, _, name = item.partition(":")
        try:
            t = float(t_text)
        except ValueError:
            t = math.nan
        if not math.isfinite(t) or t < 0 or not name:
            raise ScenarioError(f"--rocks entry {item!r}: expected TIME:ROCK with TIME >= 0 s, e.g. 20:granite")
        if name != "none" and name not in db.names():
            raise ScenarioError(f"--rocks entry {item!r}: unknown rock {name!r} (known: {', '.join(db.names())},"
                                " or none)")
        if schedule and t <= schedule[-1][0]:
            raise ScenarioError(f"--rocks entry {item!r}: times must increase ({t:g} s after {schedule[-1][0]:g} s)")
        schedule.append((t, NO_CONTACT if name == "none" else db[name]))
    return schedule or [(0.0, NO_CONTACT)]


def schedule_from_scenario(scenario, rig: RigProfile, db=None):
    """The scenario's formation as a rock schedule at rig scale: simulation-scale rock / ``rig.scale``.

    The emulated drive switches contact in one step; a layer with an engagement ramp is refused.
    """
    db = db or load_database()
    schedule = [(0.0, NO_CONTACT)]
    for i, layer in enumerate(scenario.formation):
        if layer.ramp > 0:
            raise ScenarioError(f"scenario {scenario.name}: formation[{i}].ramp = {layer.ramp:g} s: the emulated"
                                " drive switches rock contact in one step (use ramp = 0 for HIL runs)")
        rock = NO_CONTACT if layer.rock == "none" else db.scaled(layer.rock).scaled(1.0 / rig.scale)
        schedule.append((layer.start, rock))
    return schedule
