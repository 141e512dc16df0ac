"""CANopen CiA 402 master for one torque-controlled drive (the ``canopen`` package).

Bring-up in ``enable()``: wait for the drive's heartbeat, NMT pre-operational, SDO configuration
(producer heartbeat 0x1017, consumer heartbeat on this master 0x1016, max torque 0x6072 from the rig
profile, mode 0x6060 = CST, read back 0x6061 and the rated values 0x6075/0x6076 against the profile),
NMT operational, then the 402 state machine to OPERATION ENABLED driven cycle by cycle with SYNC.
The PDO mapping is the one in the EDS (fixed; see hil/eds/drillbench-rig-drive.eds):
RPDO1 controlword + target torque out, TPDO1 statusword + torque + velocity and TPDO2 current +
mode display + position back, all synchronous (transmission type 1).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can
import canopen
from canopen.network import PeriodicMessageTask
from canopen.profiles.p402 import OperationMode, State402
from canopen.sdo.exceptions import SdoError  # the base of aborts and timeouts (not exported by canopen)

from bench.model.rig import DriveSettings, RigProfile
from bench.util.settings import setting

from .bus import BusErrorListener
from .drive import Drive, Feedback
from .errors import DriveError

EDS_DIR = Path(__file__).resolve().parent / "eds"

CST = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE
MASTER_NODE_ID = 0x7F
SAMPLE_ENGAGED_INDEX = 0x2100   # manufacturer object of the rig drive: the sample lift (hil/emulated_rock.py)
STANDSTILL_RAD_S = 0.05     # quick stop: the rotor counts as stopped below this speed
# What the emulated drive's velocity actual 0x606C reports (``[drive] velocity_estimate``): "plant", the
# plant's speed at the profile's unit; "position-difference", the position actual 0x6064 (at the profile's
# position unit) differenced over the drive cycle, as a drive that estimates its speed from its encoder
# (the mean speed of the cycle: half a cycle old).
VELOCITY_ESTIMATES = ("plant", "position-difference")


@dataclass(frozen=True, kw_only=True)
class CiA402Settings(DriveSettings):
    """The ``[drive]`` table of a CiA 402 rig profile (``protocol = "cia402"``)."""

    node_id: int = setting(unit="", doc="CANopen node id of the drive", bound="[1, 127]", value_type=int)
    eds: str = setting("drillbench-rig-drive.eds", doc="EDS file of the drive (in hil/eds/ unless absolute)")
    velocity_unit_rad_s: float = setting(unit="rad/s", doc="unit of velocity actual value 0x606C", bound="> 0")
    position_unit_rad: float = setting(unit="rad", doc="unit of position actual value 0x6064", bound="> 0")
    velocity_estimate: str = setting("plant", choices=VELOCITY_ESTIMATES,
                                     doc="what the emulated drive reports as velocity actual 0x606C: the plant's "
                                         "speed, or the position actual differenced over the drive cycle")
    heartbeat_ms: int = setting(unit="ms", doc="the drive's producer heartbeat 0x1017", bound="> 0", value_type=int)
    heartbeat_timeout_ms: int = setting(unit="ms", doc="the master's consumer timeout of that heartbeat",
                                        bound="> 0", value_type=int)
    master_heartbeat_ms: int = setting(unit="ms", doc="the master's heartbeat the drive watches (0x1016 at 2.5x)",
                                       bound="> 0", value_type=int)

    @property
    def eds_path(self) -> Path:
        eds = Path(self.eds)
        return eds if eds.is_absolute() else EDS_DIR / eds

    def check(self, where: str, error) -> None:
        if not self.eds_path.is_file():
            raise error(f"{where % 'eds'}: EDS file {self.eds_path} does not exist")

    def torque_resolution_Nm(self, rig) -> float:
        """Target torque 0x6071 is in per mille of the rated torque."""
        return rig.rated_torque_Nm / 1000.0

    def speed_resolution_rad_s(self, rig) -> float:
        return self.velocity_unit_rad_s


def state_of(statusword: int) -> str:
    """The CiA 402 state name a statusword encodes."""
    for state, (mask, bits) in State402.SW_MASK.items():
        if statusword & mask == bits:
            return state
    return "UNKNOWN"


class CiA402Drive(Drive):
    """A CiA 402 drive in cyclic synchronous torque mode: SYNC starts a cycle, PDOs carry the data."""

    protocol = "cia402"
    Settings = CiA402Settings
    emulator = "hil.emulated_drive:EmulatedDrive"

    def __init__(self, bus: can.BusABC, rig: RigProfile, bringup_timeout_s: float = 2.0):
        self.rig = rig
        self.settings = settings = rig.drive
        self.bringup_timeout_s = bringup_timeout_s
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.1      # receive timeout: close() waits for it (canopen: 1 s)
        self.network.connect()
        self._bus_error = None
        assert self.network.notifier is not None   # connect() started it
        self.network.notifier.add_listener(BusErrorListener(self._on_bus_error))
        self.node = canopen.RemoteNode(settings.node_id, canopen.import_od(str(settings.eds_path), settings.node_id))
        self.network.add_node(self.node)
        self.node.tpdo.read(from_od=True)      # the mapping is fixed in the EDS (a LocalNode ignores re-mapping)
        self.node.rpdo.read(from_od=True)
        self._rpdo = self.node.rpdo[1]
        self._new = threading.Condition()
        self._tpdo1 = None
        self._feedback = None
        self._fresh = False
        self._cycle = 0
        self._emergency = None
        self._mode_display = None
        self._max_torque_per_mille = int(1000 * rig.max_torque_Nm / rig.rated_torque_Nm)
        self._controlword = State402.CW_DISABLE_VOLTAGE
        self.node.tpdo[1].add_callback(self._on_tpdo1)
        self.node.tpdo[2].add_callback(self._on_tpdo2)
        self.node.emcy.add_callback(self._on_emcy)
        self._heartbeat_task: PeriodicMessageTask | None = None
        # bound of the quick stop ramp [s]; from the drive's quick-stop deceleration 0x6085 at enable()
        self.quick_stop_timeout_s = 2.0

    # -- reception (notifier thread) ---------------------------------------------------------
    def _on_bus_error(self, exc):
        # the notifier thread ends after this; without a handler it would die with a traceback
        self._bus_error = f"{type(exc).__name__}: {exc}"
        with self._new:
            self._new.notify_all()      # a waiting read_feedback returns at once

    @property
    def bus_error(self) -> str | None:
        return self._bus_error

    def _on_tpdo1(self, pdo):
        self._tpdo1 = (pdo[0x6041].raw, pdo[0x6077].raw, pdo[0x606C].raw)

    def _on_tpdo2(self, pdo):
        # TPDO2 follows TPDO1 of the same SYNC (one sender, in order): the sample is complete now
        if self._tpdo1 is None:
            return
        statusword, torque_pm, velocity = self._tpdo1
        rig, settings = self.rig, self.settings
        state = state_of(statusword)
        fb = Feedback(
            omega_1=velocity * settings.velocity_unit_rad_s,
            torque=torque_pm / 1000.0 * rig.rated_torque_Nm,
            current=pdo[0x6078].raw / 1000.0 * rig.rated_current_A,
            status=statusword, state=state, timestamp=time.monotonic(),
            phi_1=pdo[0x6064].raw * settings.position_unit_rad, cycle=self._cycle,
            operating=state == "OPERATION ENABLED")
        self._mode_display = pdo[0x6061].raw
        with self._new:
            self._feedback = fb
            self._fresh = True
            self._new.notify_all()

    def _on_emcy(self, error):
        if error.code:                      # code 0 is "error reset / no error"
            self._emergency = f"emergency 0x{error.code:04X} ({error.get_desc() or 'drive error'})"

    # -- Drive interface ---------------------------------------------------------------------
    def start_cycle(self) -> float:
        """SYNC: the drive latches the last command and answers with TPDO1/TPDO2 of this cycle."""
        self._cycle += 1
        with self._new:
            self._fresh = False
        t = time.monotonic()
        self.network.sync.transmit()
        return t

    sync = start_cycle

    def read_feedback(self, timeout_s: float) -> Feedback | None:
        with self._new:
            if not self._fresh:
                self._new.wait(timeout_s)
            if not self._fresh:
                return None
            self._fresh = False
            return self._feedback

    def _send(self, controlword: int, torque_Nm: float):
        per_mille = round(1000.0 * torque_Nm / self.rig.rated_torque_Nm)
        # last line of defence on the master side: whatever the caller did, never above the profile
        per_mille = max(-self._max_torque_per_mille, min(self._max_torque_per_mille, per_mille))
        self._controlword = controlword
        self._rpdo[0x6040].raw = controlword
        self._rpdo[0x6071].raw = per_mille
        self._rpdo.transmit()

    def set_torque(self, torque_Nm: float) -> None:
        self._send(State402.CW_OPERATION_ENABLED, torque_Nm)

    @property
    def max_torque_Nm(self) -> float:
        return self._max_torque_per_mille / 1000.0 * self.rig.rated_torque_Nm

    @property
    def state(self) -> str:
        return self._feedback.state if self._feedback is not None else "UNKNOWN"

    @property
    def operating(self) -> bool:
        return self._feedback is not None and self._feedback.operating

    @property
    def fault(self) -> str | None:
        if self._feedback is not None and self._feedback.state in ("FAULT", "FAULT REACTION ACTIVE"):
            return f"drive in {self._feedback.state}" + (f", {self._emergency}" if self._emergency else "")
        if self._emergency:
            return self._emergency
        seen = self.node.nmt.timestamp
        if self._heartbeat_task is not None and seen is not None:
            # nmt.timestamp is the receive time stamp of the bus (time.time() based)
            age = time.time() - seen
            if age > self.settings.heartbeat_timeout_ms / 1000.0:
                return f"drive heartbeat lost ({age * 1000:.0f} ms since the last one)"
        return None

    def _cycle_until(self, wanted, controlword_for, timeout_s: float) -> Feedback:
        """SYNC every period until ``wanted(feedback)``; ``controlword_for(state)`` is sent in between."""
        deadline = time.monotonic() + timeout_s
        fb = None
        while time.monotonic() < deadline:
            start = time.monotonic()
            self.sync()
            fb = self.read_feedback(self.rig.period_s * 5) or fb
            if fb is not None and wanted(fb):
                return fb
            self._send(controlword_for(fb.state if fb else "UNKNOWN"), 0.0)
            time.sleep(max(0.0, self.rig.period_s - (time.monotonic() - start)))
        state = fb.state if fb else "no feedback"
        raise DriveError(f"node {self.settings.node_id}: timeout after {timeout_s:g} s (last state: {state})"
                         + (self._fault_detail() if state == "FAULT" else ""))

    def _fault_detail(self) -> str:
        """Why a drive stays in FAULT, from its error code 0x603F (CiA 402) and register 0x1001."""
        try:
            code, register = self.node.sdo[0x603F].raw, self.node.sdo[0x1001].raw
        except (SdoError, KeyError):
            return "; the drive refused the fault reset (its cause is still present)"
        description = canopen.emcy.EmcyError(code, register, b"", 0.0).get_desc() or "drive error"
        return (f"; it refused the fault reset: error code 0x{code:04X} ({description}), error register"
                f" 0x{register:02X} - the cause is still present; remove it (or reset the drive) and retry")

    def wait_ready(self, timeout_s: float | None = None) -> None:
        """The drive's heartbeat (default timeout: three heartbeat periods, at least 1 s)."""
        settings = self.settings
        timeout_s = max(1.0, 3 * settings.heartbeat_ms / 1000.0) if timeout_s is None else timeout_s
        try:
            self.node.nmt.wait_for_heartbeat(timeout=timeout_s)
        except canopen.nmt.NmtError:
            raise DriveError(f"no heartbeat from CANopen node {settings.node_id}: is the drive powered and on"
                             " this bus?") from None

    def engage_sample(self, engaged: bool) -> None:
        """SDO write of the rig's manufacturer object 0x2100 "sample engaged" (hil/emulated_rock.py)."""
        try:
            self.node.sdo[SAMPLE_ENGAGED_INDEX].raw = int(engaged)
        except (SdoError, KeyError, AttributeError) as exc:
            raise DriveError(f"the drive refused 0x{SAMPLE_ENGAGED_INDEX:04X} 'sample engaged' ({exc})") from None

    def enable(self) -> None:
        rig, node, settings = self.rig, self.node, self.settings
        self.wait_ready()
        node.nmt.state = "PRE-OPERATIONAL"
        try:
            node.sdo[0x1017].raw = settings.heartbeat_ms
            node.sdo[0x1016][1].raw = (MASTER_NODE_ID << 16) | int(2.5 * settings.master_heartbeat_ms)
            rated_torque = node.sdo[0x6076].raw / 1000.0
            rated_current = node.sdo[0x6075].raw / 1000.0
            if abs(rated_torque - rig.rated_torque_Nm) > 1e-3 or abs(rated_current - rig.rated_current_A) > 1e-3:
                raise DriveError(
                    f"node {settings.node_id} reports rated torque {rated_torque:g} Nm / current {rated_current:g} A,"
                    f" rig profile {rig.name} says {rig.rated_torque_Nm:g} Nm / {rig.rated_current_A:g} A")
            if not node.sdo[0x6502].raw & OperationMode.SUPPORTED["CYCLIC SYNCHRONOUS TORQUE"]:
                raise DriveError(f"node {settings.node_id} does not support cyclic synchronous torque mode")
            node.sdo[0x6072].raw = self._max_torque_per_mille
            if 0x6085 in node.object_dictionary:     # ramp time from the limit speed, plus settling
                deceleration = node.sdo[0x6085].raw * settings.velocity_unit_rad_s
                if deceleration > 0:
                    self.quick_stop_timeout_s = rig.max_speed_rad_s / deceleration + 0.5
            node.sdo[0x6060].raw = CST
            mode = node.sdo[0x6061].raw
        except SdoError as exc:
            raise DriveError(f"node {settings.node_id}: SDO configuration failed: {exc}") from None
        if mode != CST:
            raise DriveError(f"node {settings.node_id} did not switch to CST mode (mode display reads {mode})")
        self._heartbeat_task = self.network.send_periodic(0x700 + MASTER_NODE_ID, bytes([0x05]),
                                                          settings.master_heartbeat_ms / 1000.0)
        node.nmt.state = "OPERATIONAL"

        def next_controlword(state):
            if state == "FAULT":
                # fault reset needs a rising edge of bit 7
                return State402.CW_SWITCH_ON_DISABLED if not self._controlword & 0x80 \
                    else State402.CW_DISABLE_VOLTAGE
            target = State402.next_state_indirect(state) if state not in (
                "SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON") else \
                {"SWITCH ON DISABLED": "READY TO SWITCH ON", "READY TO SWITCH ON": "SWITCHED ON",
                 "SWITCHED ON": "OPERATION ENABLED"}[state]
            return State402.TRANSITIONTABLE.get((state, target), State402.CW_DISABLE_VOLTAGE)

        fb = self._cycle_until(lambda f: f.state == "OPERATION ENABLED", next_controlword, self.bringup_timeout_s)
        if self._mode_display != CST:
            raise DriveError(f"node {settings.node_id} is enabled but its mode display reads {self._mode_display}, not CST")
        self._emergency = None
        return fb

    def quick_stop(self) -> None:
        """QUICK STOP with zero torque, SYNC by SYNC until the drive has ramped the rotor to standstill.

        CiA 402: the power stage is disabled only after the quick stop ramp, so the caller's
        ``disable()`` must not come earlier. Returns once the drive reports standstill
        (|velocity| <= ``STANDSTILL_RAD_S``), disabled itself (option 0-4) or faulted, after
        ``quick_stop_timeout_s`` at the latest, or at once when the feedback stays away. Never
        raises: this runs on the way out of errors, possibly with the bus gone.
        """
        deadline = time.monotonic() + self.quick_stop_timeout_s
        misses = 0
        try:
            while time.monotonic() < deadline and misses < 3:
                start = time.monotonic()
                self._send(State402.CW_QUICK_STOP, 0.0)
                self.sync()
                fb = self.read_feedback(self.rig.period_s * 3)
                misses = misses + 1 if fb is None else 0
                if fb is not None and (fb.state in ("SWITCH ON DISABLED", "FAULT") or (
                        fb.state == "QUICK STOP ACTIVE" and abs(fb.omega_1) <= STANDSTILL_RAD_S)):
                    return
                time.sleep(max(0.0, self.rig.period_s - (time.monotonic() - start)))
        except (can.CanError, OSError):
            pass

    def disable(self) -> None:
        try:
            for _ in range(3):
                self._send(State402.CW_DISABLE_VOLTAGE, 0.0)
                self.sync()
                fb = self.read_feedback(self.rig.period_s * 3)
                if fb is not None and fb.state in ("SWITCH ON DISABLED", "FAULT"):
                    break
            self.node.nmt.state = "PRE-OPERATIONAL"
        except (can.CanError, OSError):
            pass

    def close(self) -> None:
        if self._heartbeat_task is not None:
            self._heartbeat_task.stop()
            self._heartbeat_task = None
        try:
            self.network.disconnect()
        except (can.CanError, OSError):
            pass        # canopen re-raises the notifier's last bus error: the loop already reported it as the stop
