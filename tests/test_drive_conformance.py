"""CiA 301 / 402 conformance of the emulated rig drive, driven by masters that are not the project's.

Two masters: ``RawMaster`` below writes the frames from the standards by hand (NMT 0x000, SYNC 0x080,
SDO 0x600+id expedited transfers, RPDO1 0x200+id, heartbeat 0x700+id) and decodes the answers
itself; and canopen's own ``BaseNode402``. The expectations come from the standards (CiA 301 NMT
services, heartbeat, EMCY and SDO abort codes; CiA 402 state machine, quick stop / fault reaction)
and from the rig's physics (J dw/dt = T). Item numbers refer to issue 15. Most cases run on
python-can's virtual bus with the stand-alone rigid plant (fast); the lost-master and dead-bus
cases run the drive as ``drillbench emulate-drive`` in its own process over the loopback hub.
"""

import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import canopen
import pytest
from canopen.profiles.p402 import BaseNode402, State402
from hil_helpers import hold_the_gil

from hil.bus import open_bus
from hil.emulated_drive import EmulatedDrive, next_state
from hil.emulator_plant import make_plant
from hil.errors import BusError
from hil.hub import start_hub_thread
from hil.rig import load_rig

REPO = Path(__file__).resolve().parents[1]
RIG = load_rig("paper-rig")
NODE = RIG.drive.node_id
MASTER = 0x7F
J = RIG.plant.J_M + RIG.plant.J_L
H = RIG.period_s
VELOCITY_UNIT = RIG.drive.velocity_unit_rad_s

# CiA 301 SDO abort codes
ABORT_READ_ONLY = 0x06010002
ABORT_VALUE_RANGE = 0x06090030


def state_of(statusword: int) -> str:
    for state, (mask, bits) in State402.SW_MASK.items():
        if statusword & mask == bits:
            return state
    return "UNKNOWN"


class _Recorder(can.Listener):
    def __init__(self, on_frame, on_error):
        self._on_frame, self._on_error = on_frame, on_error

    def on_message_received(self, msg):
        self._on_frame(msg)

    def on_error(self, exc):
        self._on_error(exc)                # the bus went away (dead hub): recorded, no thread traceback


class RawMaster:
    """A CANopen master written frame by frame from CiA 301 / 402 (python-can only)."""

    def __init__(self, bus, node_id=NODE):
        self.bus = bus
        self.id = node_id
        self.frames = []                      # (monotonic time, can id, data) of every frame received
        self._new = threading.Condition()
        self._heartbeats = {}
        self.bus_errors = []
        self._notifier = can.Notifier(bus, [_Recorder(self._on_frame, self.bus_errors.append)], timeout=0.05)

    def _on_frame(self, msg):
        with self._new:
            self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))
            self._new.notify_all()

    def close(self):
        for task in self._heartbeats.values():
            task.stop()
        self._notifier.stop()
        self.bus.shutdown()

    def send(self, can_id, data=b""):
        self.bus.send(can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False))

    # -- services ---------------------------------------------------------------------------
    def nmt(self, command, node=None):
        self.send(0x000, [command, self.id if node is None else node])

    def sync(self):
        self.send(0x080)

    def rpdo(self, controlword, torque_per_mille=0):
        self.send(0x200 + self.id, struct.pack("<Hh", controlword, torque_per_mille))

    def heartbeat(self, on=True, node=MASTER, period_s=0.05):
        if on and node not in self._heartbeats:
            msg = can.Message(arbitration_id=0x700 + node, data=[0x05], is_extended_id=False)
            self._heartbeats[node] = self.bus.send_periodic(msg, period_s)
        elif not on and node in self._heartbeats:
            self._heartbeats.pop(node).stop()

    def mark(self) -> int:
        with self._new:
            return len(self.frames)

    def received(self, can_id, since=0):
        with self._new:
            return [data for _, cid, data in self.frames[since:] if cid == can_id]

    def wait_for(self, can_id, since, timeout=1.0, match=lambda data: True):
        """The first frame with ``can_id`` after mark ``since`` that ``match``es (None on timeout)."""
        deadline = time.monotonic() + timeout
        with self._new:
            while True:
                for _, cid, data in self.frames[since:]:
                    if cid == can_id and match(data):
                        return data
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._new.wait(left)

    def sdo(self, request: bytes, timeout=1.0):
        since = self.mark()
        self.send(0x600 + self.id, request.ljust(8, b"\0"))
        return self.wait_for(0x580 + self.id, since, timeout, lambda d: d[1:4] == request[1:4])

    def upload(self, index, sub=0, signed=False, timeout=1.0):
        """Expedited SDO upload: the value, or ("abort", code); None when the drive does not answer."""
        reply = self.sdo(bytes([0x40]) + struct.pack("<HB", index, sub), timeout)
        if reply is None:
            return None
        if reply[0] == 0x80:
            return "abort", struct.unpack_from("<I", reply, 4)[0]
        size = 4 - ((reply[0] >> 2) & 3) if reply[0] & 0x01 else 4
        return int.from_bytes(reply[4:4 + size], "little", signed=signed)

    def download(self, index, sub, value, size):
        """Expedited SDO download: None when confirmed, else the abort code."""
        command = 0x23 | ((4 - size) << 2)
        reply = self.sdo(bytes([command]) + struct.pack("<HB", index, sub)
                         + int(value).to_bytes(size, "little", signed=value < 0))
        assert reply is not None, f"no SDO reply for 0x{index:04X}:{sub}"
        return struct.unpack_from("<I", reply, 4)[0] if reply[0] == 0x80 else None

    # -- a CST master cycle -----------------------------------------------------------------
    def cycle(self, controlword, torque_per_mille=0, n=1, expect_tpdo=True):
        """``n`` cycles of RPDO1 then SYNC; the last TPDO1 as (statusword, torque, velocity [rad/s])."""
        tpdo = None
        for _ in range(n):
            since = self.mark()
            self.rpdo(controlword, torque_per_mille)
            self.sync()
            data = self.wait_for(0x180 + self.id, since, timeout=0.2 if expect_tpdo else 0.0)
            if data is not None:
                statusword, torque, velocity = struct.unpack("<Hhi", data)
                tpdo = (statusword, torque, velocity * VELOCITY_UNIT)
            time.sleep(H)
        return tpdo

    def bring_up(self):
        """NMT pre-operational, CST by SDO, NMT operational, 402 to OPERATION ENABLED (2, 3, 4)."""
        self.nmt(0x80)
        assert self.download(0x6060, 0, 10, 1) is None
        self.nmt(0x01)
        for controlword in (State402.CW_SHUTDOWN, State402.CW_SWITCH_ON, State402.CW_OPERATION_ENABLED):
            tpdo = self.cycle(controlword)
        assert state_of(tpdo[0]) == "OPERATION ENABLED", hex(tpdo[0])
        return tpdo


def emcy_codes(master, since=0):
    return [struct.unpack_from("<H", d)[0] for d in master.received(0x80 + NODE, since)]


@pytest.fixture
def rig():
    """(RawMaster, EmulatedDrive, bus config) on a fresh virtual bus; the master listens before power-on."""
    cfg = {"interface": "virtual", "channel": f"conf-{uuid.uuid4().hex}"}
    master = RawMaster(open_bus(cfg))
    drive = EmulatedDrive(open_bus(cfg), RIG, plant=make_plant(RIG.plant, kind="rigid")).start()
    yield master, drive, cfg
    drive.close()
    master.close()


# -- item 6: boot-up, heartbeat producer ---------------------------------------------------------
def test_boot_up_then_heartbeat_carrying_the_nmt_state(rig):
    master, drive, _ = rig
    assert master.wait_for(0x700 + NODE, 0, match=lambda d: d == b"\x00") is not None     # boot-up
    assert master.wait_for(0x700 + NODE, 0, match=lambda d: d == b"\x7f") is not None     # pre-operational
    for command, code in ((0x01, 0x05), (0x02, 0x04), (0x80, 0x7F)):
        since = master.mark()
        master.nmt(command)
        assert master.wait_for(0x700 + NODE, since, match=lambda d: d == bytes([code])) is not None, hex(command)
    assert master.received(0x700 + NODE).index(b"\x00") == 0    # the boot-up came before any heartbeat
    # 0x1017 = 0 switches the producer off; a new time switches it on again
    assert master.download(0x1017, 0, 0, 2) is None
    time.sleep(0.05)
    since = master.mark()
    time.sleep(0.3)
    assert not master.received(0x700 + NODE, since)
    assert master.download(0x1017, 0, 50, 2) is None
    assert master.wait_for(0x700 + NODE, master.mark(), timeout=0.5) == b"\x7f"


# -- item 1: what each NMT state allows ---------------------------------------------------------
def test_pdos_only_in_operational_and_sdo_not_in_stopped(rig):
    master, drive, _ = rig
    # PRE-OPERATIONAL: SDO yes, no TPDO on SYNC, RPDOs not executed
    since = master.mark()
    master.cycle(State402.CW_SHUTDOWN, n=3, expect_tpdo=False)
    assert not master.received(0x180 + NODE, since) and not master.received(0x280 + NODE, since)
    assert state_of(master.upload(0x6041)) == "SWITCH ON DISABLED"
    # OPERATIONAL: TPDO1 + TPDO2 on every SYNC, the RPDO acts (transition 2)
    master.nmt(0x01)
    since = master.mark()
    tpdo = master.cycle(State402.CW_SHUTDOWN, n=3)
    assert len(master.received(0x180 + NODE, since)) == 3 and len(master.received(0x280 + NODE, since)) == 3
    assert state_of(tpdo[0]) == "READY TO SWITCH ON"
    # STOPPED: neither PDO nor SDO (only NMT and heartbeat)
    master.nmt(0x02)
    since = master.mark()
    master.cycle(State402.CW_DISABLE_VOLTAGE, n=3, expect_tpdo=False)
    assert not master.received(0x180 + NODE, since)
    assert master.upload(0x6041, timeout=0.3) is None
    master.nmt(0x80)
    assert state_of(master.upload(0x6041)) == "READY TO SWITCH ON"       # the RPDO in STOPPED did nothing


@pytest.mark.parametrize("command", [0x80, 0x02], ids=["pre-operational", "stopped"])
def test_leaving_operational_while_enabled_stops_the_motor(rig, command):
    master, drive, _ = rig
    master.heartbeat()
    master.bring_up()
    speed = master.cycle(State402.CW_OPERATION_ENABLED, 250, n=25)[2]
    assert speed > 5.0                              # 0.2 Nm on the free rig: about 44 rad/s^2
    since = master.mark()
    master.nmt(command)
    # the master keeps commanding enable + 250 per mille: ignored outside OPERATIONAL
    master.cycle(State402.CW_OPERATION_ENABLED, 250, n=40, expect_tpdo=False)
    assert not master.received(0x180 + NODE, since)
    if command == 0x02:
        master.nmt(0x80)                            # SDO needs PRE-OPERATIONAL again
    assert abs(master.upload(0x606C, signed=True) * VELOCITY_UNIT) < 0.05
    assert state_of(master.upload(0x6041)) == "FAULT"     # 0x6007 = 1: fault signal
    assert 0x8100 in emcy_codes(master, since)
    assert drive.torque_ref == 0.0


# -- item 2: fault reset once the cause is gone --------------------------------------------------
def test_fault_reset_after_heartbeat_loss_needs_the_heartbeat_back_and_a_rising_edge(rig):
    master, drive, _ = rig
    master.heartbeat()
    master.bring_up()
    since = master.mark()
    master.heartbeat(False)
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and 0x8130 not in emcy_codes(master, since):
        master.cycle(State402.CW_OPERATION_ENABLED)
    assert 0x8130 in emcy_codes(master, since)
    assert state_of(master.cycle(State402.CW_OPERATION_ENABLED, n=3)[0]) == "FAULT"
    assert master.upload(0x1001) == 0x11           # item 7: generic + communication error
    assert master.upload(0x603F) == 0x8130
    # the cause is still there: a rising edge of bit 7 does not reset
    master.cycle(State402.CW_DISABLE_VOLTAGE)
    assert state_of(master.cycle(State402.CW_SWITCH_ON_DISABLED, n=2)[0]) == "FAULT"
    # heartbeat back: the next rising edge resets (15), with the EMCY "error reset"
    master.heartbeat()
    time.sleep(0.1)
    since = master.mark()
    master.cycle(State402.CW_DISABLE_VOLTAGE)
    assert state_of(master.cycle(State402.CW_SWITCH_ON_DISABLED)[0]) == "SWITCH ON DISABLED"
    assert emcy_codes(master, since) == [0x0000]
    assert master.upload(0x1001) == 0 and master.upload(0x603F) == 0
    for controlword in (State402.CW_SHUTDOWN, State402.CW_SWITCH_ON, State402.CW_OPERATION_ENABLED):
        tpdo = master.cycle(controlword)
    assert state_of(tpdo[0]) == "OPERATION ENABLED"


def test_a_stall_of_the_process_is_not_a_lost_master_and_a_silent_master_still_is(rig):
    # the master and the emulated drive share this process: a stall of it stops the master's heartbeat,
    # its SYNC and the drive's supervisor alike, and no real drive would have been stopped with them
    master, drive, _ = rig
    master.heartbeat()
    master.bring_up()
    consumer_s = (master.upload(0x1016, 1) & 0xFFFF) / 1000.0
    sync_timeout_s = master.upload(0x2000) / 1000.0
    assert consumer_s > 0 and sync_timeout_s > 0
    stall_s = max(consumer_s, sync_timeout_s) + 0.15
    since = master.mark()
    hold_the_gil(stall_s)
    tpdo = master.cycle(State402.CW_OPERATION_ENABLED, n=int(consumer_s / H) + 5)
    assert drive.stalls.count >= 1 and drive.stalls.longest_s > stall_s - 0.05, drive.stalls.as_dict()
    assert emcy_codes(master, since) == [] and state_of(tpdo[0]) == "OPERATION ENABLED"
    # a master that does stop its heartbeat while the drive runs is found after the consumer time
    since = master.mark()
    stopped_at = time.monotonic()
    master.heartbeat(False)
    while time.monotonic() < stopped_at + 2.0 and 0x8130 not in emcy_codes(master, since):
        master.cycle(State402.CW_OPERATION_ENABLED)
    assert 0x8130 in emcy_codes(master, since)
    found_at = next(t for t, cid, data in master.frames[since:] if cid == 0x80 + NODE
                    and struct.unpack_from("<H", data)[0] == 0x8130)
    assert consumer_s - 0.06 <= found_at - stopped_at <= consumer_s + drive.stalls.total_s + 0.5


def test_basenode402_brings_the_drive_up_and_resets_it_from_a_fault(rig):
    _, drive, cfg = rig
    network = canopen.Network(open_bus(cfg))
    network.NOTIFIER_CYCLE = 0.05      # disconnect() waits for one receive timeout (canopen: 1 s)
    network.connect()
    node = BaseNode402(NODE, str(RIG.drive.eds_path))
    network.add_node(node)
    heartbeat = None
    try:
        node.nmt.wait_for_heartbeat(2.0)
        node.nmt.state = "PRE-OPERATIONAL"
        node.setup_402_state_machine(read_pdos=True)
        node.sdo[0x6060].raw = 10
        heartbeat = network.send_periodic(0x700 + MASTER, [0x05], 0.05)
        network.sync.start(H)
        node.nmt.state = "OPERATIONAL"
        node.rpdo[1].start(H)             # a synchronous RPDO is sent only when started (canopen)
        node.state = "OPERATION ENABLED"
        assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
        heartbeat.stop()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and node.state != "FAULT":
            node.check_statusword()
        assert node.state == "FAULT"
        heartbeat = network.send_periodic(0x700 + MASTER, [0x05], 0.05)
        time.sleep(0.1)
        node.reset_from_fault()
        assert node.state == "OPERATION ENABLED"
    finally:
        if heartbeat is not None:
            heartbeat.stop()
        network.sync.stop()
        node.rpdo[1].stop()
        network.disconnect()


def test_nmt_reset_node_clears_the_fault_and_restores_power_on_values(rig):
    master, drive, _ = rig
    assert master.download(0x1017, 0, 50, 2) is None
    assert master.download(0x6072, 0, 500, 2) is None
    assert master.download(0x605A, 0, 2, 2) is None
    master.heartbeat()
    master.bring_up()
    master.heartbeat(False)
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and state_of(master.upload(0x6041)) != "FAULT":
        master.cycle(State402.CW_OPERATION_ENABLED)
    assert state_of(master.upload(0x6041)) == "FAULT"
    # reset communication: boot-up, communication objects back, the application (and its fault) stays
    since = master.mark()
    master.nmt(0x82)
    assert master.wait_for(0x700 + NODE, since) == b"\x00"
    assert master.upload(0x1017) == 100 and master.upload(0x6072) == 500
    assert state_of(master.upload(0x6041)) == "FAULT"
    # reset node: boot-up, everything at power-on values, the fault gone
    since = master.mark()
    master.nmt(0x81)
    assert master.wait_for(0x700 + NODE, since) == b"\x00"
    assert master.wait_for(0x700 + NODE, since, match=lambda d: d == b"\x7f") is not None
    assert state_of(master.upload(0x6041)) == "SWITCH ON DISABLED"
    assert (master.upload(0x1001), master.upload(0x1017), master.upload(0x6072), master.upload(0x605A),
            master.upload(0x6060)) == (0, 100, 1000, 6, 0)
    master.bring_up()                                # and a master can start again


# -- item 3: heartbeat consumer from 0x1016 ------------------------------------------------------
def test_heartbeat_consumer_follows_a_changed_node_id_and_time(rig):
    master, drive, _ = rig
    assert master.download(0x1016, 1, (0x05 << 16) | 150, 4) is None
    assert master.upload(0x1016, 1) == (0x05 << 16) | 150
    master.heartbeat(node=0x05)
    master.bring_up()                                # no heartbeat from 0x7F at all: not monitored now
    assert state_of(master.cycle(State402.CW_OPERATION_ENABLED, n=40)[0]) == "OPERATION ENABLED"
    since = master.mark()
    master.heartbeat(False, node=0x05)
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and 0x8130 not in emcy_codes(master, since):
        master.cycle(State402.CW_OPERATION_ENABLED)
    assert 0x8130 in emcy_codes(master, since)
    assert state_of(master.cycle(State402.CW_OPERATION_ENABLED, n=2)[0]) == "FAULT"


# -- item 4: SDO reads of live values ------------------------------------------------------------
def test_sdo_reads_return_the_values_the_pdos_carry(rig):
    master, drive, _ = rig
    master.bring_up()
    master.cycle(State402.CW_OPERATION_ENABLED, 250, n=20)
    since = master.mark()
    master.rpdo(State402.CW_OPERATION_ENABLED, 250)
    master.sync()                                   # the last SYNC: nothing moves after it
    tpdo1 = master.wait_for(0x180 + NODE, since)
    tpdo2 = master.wait_for(0x280 + NODE, since)
    statusword, torque, velocity = struct.unpack("<Hhi", tpdo1)
    current, mode, position = struct.unpack("<hbi", tpdo2)
    assert velocity > 0 and position > 0 and torque > 0 and current > 0
    assert master.upload(0x6041) == statusword
    assert master.upload(0x6077, signed=True) == torque
    assert master.upload(0x606C, signed=True) == velocity
    assert master.upload(0x6078, signed=True) == current
    assert master.upload(0x6064, signed=True) == position
    assert master.upload(0x6061) == mode == 10
    assert master.upload(0x6040) == State402.CW_OPERATION_ENABLED
    assert master.upload(0x6071, signed=True) == 250


# -- item 5: fixed objects are read-only, option codes honoured or refused -----------------------
@pytest.mark.parametrize("index, sub, size", [(0x1400, 1, 4), (0x1400, 2, 1), (0x1600, 0, 1), (0x1600, 1, 4),
                                              (0x1800, 1, 4), (0x1801, 2, 1), (0x1A00, 0, 1), (0x1A01, 3, 4),
                                              (0x1005, 0, 4), (0x6041, 0, 2)])
def test_pdo_configuration_and_fixed_objects_refuse_writes(rig, index, sub, size):
    master, drive, _ = rig
    before = master.upload(index, sub)
    assert master.download(index, sub, 0x1234 if size > 1 else 3, size) == ABORT_READ_ONLY
    assert master.upload(index, sub) == before


def test_option_codes_outside_the_implemented_ones_are_refused(rig):
    master, drive, _ = rig
    for value in (1, 4, 5, 8, -1, 9):
        assert master.download(0x605A, 0, value, 2) == ABORT_VALUE_RANGE, value
    for value in (1, 4, -1):
        assert master.download(0x605E, 0, value, 2) == ABORT_VALUE_RANGE, value
    assert master.download(0x6007, 0, 0, 2) == ABORT_VALUE_RANGE
    assert master.download(0x6060, 0, 1, 1) == ABORT_VALUE_RANGE       # profile position: CST only
    assert master.upload(0x605A) == 6
    for value in (0, 2, 3, 6, 7):
        assert master.download(0x605A, 0, value, 2) is None
        assert master.upload(0x605A) == value


# -- item 7: controlword 0x0F in READY TO SWITCH ON ----------------------------------------------
def test_enable_operation_in_ready_to_switch_on_is_transitions_3_and_4(rig):
    master, drive, _ = rig
    master.nmt(0x01)
    assert state_of(master.cycle(State402.CW_SHUTDOWN)[0]) == "READY TO SWITCH ON"
    assert state_of(master.cycle(State402.CW_OPERATION_ENABLED)[0]) == "OPERATION ENABLED"


def test_state_machine_has_every_transition_of_the_standard():
    # canopen's master-side table (independent of ours): the controlword it sends for from -> to
    for (from_state, to_state), controlword in State402.TRANSITIONTABLE.items():
        if from_state in ("START", "FAULT REACTION ACTIVE", "NOT READY TO SWITCH ON"):
            continue
        assert next_state(from_state, controlword, 0, False) == to_state, (from_state, to_state)
    assert next_state("READY TO SWITCH ON", 0x0F, 0x06, False) == "OPERATION ENABLED"        # 3 + 4
    assert next_state("SWITCHED ON", 0x02, 0x07, False) == "SWITCH ON DISABLED"              # 10
    assert next_state("READY TO SWITCH ON", 0x02, 0x06, False) == "SWITCH ON DISABLED"       # 7
    # 16 only for quick-stop options 5-8; never into OPERATION ENABLED outside NMT OPERATIONAL
    assert next_state("QUICK STOP ACTIVE", 0x0F, 0x02, False, quick_stop_option=6) == "OPERATION ENABLED"
    assert next_state("QUICK STOP ACTIVE", 0x0F, 0x02, False, quick_stop_option=2) == "QUICK STOP ACTIVE"
    assert next_state("SWITCHED ON", 0x0F, 0x07, False, enable_allowed=False) == "SWITCHED ON"
    # fault reset: rising edge of bit 7, cause gone
    assert next_state("FAULT", 0x80, 0x00, False) == "SWITCH ON DISABLED"
    assert next_state("FAULT", 0x80, 0x80, False) == "FAULT"
    assert next_state("FAULT", 0x80, 0x00, True) == "FAULT"


# -- item 12 (drive side): quick stop ramps to standstill before disabling ------------------------
@pytest.mark.parametrize("option", [0, 2, 3, 6])
def test_quick_stop_follows_its_option_code(rig, option):
    master, drive, _ = rig
    deceleration = 50.0                                 # rad/s^2, 0x6085 in mrad/s^2
    assert master.download(0x6085, 0, int(deceleration / VELOCITY_UNIT), 4) is None
    assert master.download(0x605A, 0, option, 2) is None
    master.bring_up()
    speed = master.cycle(State402.CW_OPERATION_ENABLED, 250, n=30)[2]
    states, speeds, torques = [], [], []
    for _ in range(45):
        statusword, torque, velocity = master.cycle(State402.CW_QUICK_STOP)
        states.append(state_of(statusword))
        speeds.append(velocity)
        torques.append(torque)
    max_torque = 1000                                   # per mille, 0x6072
    if option == 0:                                      # disable drive function: coasting, torque off
        assert states[0] == "QUICK STOP ACTIVE" and set(states[1:]) == {"SWITCH ON DISABLED"}
        # no friction on the free rig: one more period at the old torque (it acts until the SYNC that
        # latches the quick stop), then the torque still in the converter lag: + T (h + tau_pc) / J
        torque_Nm = 0.25 * RIG.rated_torque_Nm
        assert speeds[-1] == pytest.approx(speed + torque_Nm * (H + RIG.plant.tau_pc) / J, rel=0.01)
        return
    stopped = next(i for i, v in enumerate(speeds) if v < 0.02)        # first sample at (or past) zero
    assert all(s == "QUICK STOP ACTIVE" for s in states[:stopped])     # disabled only after standstill
    assert all(abs(t) <= max_torque for t in torques)                   # within the drive's limit
    assert all(b <= a + 1e-3 for a, b in zip(speeds, speeds[1:stopped]))     # braking all the way down
    assert min(speeds) > -0.02 * speed                                  # hardly any undershoot
    if option in (2, 6):                 # the 0x6085 ramp: v0 / (a h) cycles plus the speed loop's settling
        assert speed / (deceleration * H) - 2 <= stopped <= speed / (deceleration * H) + 8
    else:                                # at max torque: no slower than T_max / J
        assert stopped <= speed / (RIG.max_torque_Nm / J * H) + 8
    final = "QUICK STOP ACTIVE" if option >= 5 else "SWITCH ON DISABLED"
    assert states[-1] == final and abs(speeds[-1]) < 0.02


# -- item 8 (drive side, in process): SYNC lost ------------------------------------------------
def test_lost_sync_stops_the_motor_and_the_drive_recovers_when_sync_returns(rig):
    master, drive, _ = rig
    master.heartbeat()                                   # the heartbeat goes on: only SYNC stops
    master.bring_up()
    assert master.cycle(State402.CW_OPERATION_ENABLED, 250, n=25)[2] > 5.0
    since = master.mark()
    # no SYNC: after its SYNC timeout the drive faults and its own clock ramps the rotor down
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not (
            state_of(master.upload(0x6041)) == "FAULT" and abs(master.upload(0x606C, signed=True)) < 50):
        time.sleep(0.05)
    assert 0x8100 in emcy_codes(master, since)
    assert state_of(master.upload(0x6041)) == "FAULT"
    assert abs(master.upload(0x606C, signed=True) * VELOCITY_UNIT) < 0.05
    master.cycle(State402.CW_DISABLE_VOLTAGE)
    assert state_of(master.cycle(State402.CW_SWITCH_ON_DISABLED)[0]) == "SWITCH ON DISABLED"
    for controlword in (State402.CW_SHUTDOWN, State402.CW_OPERATION_ENABLED):
        tpdo = master.cycle(controlword)
    assert state_of(tpdo[0]) == "OPERATION ENABLED"


# -- item 10: handshake timeout on the socketcand transport ---------------------------------------
def test_socketcand_port_that_accepts_but_never_greets_is_a_bus_error():
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    accepted = []
    thread = threading.Thread(target=lambda: accepted.extend(server.accept() for _ in range(2)), daemon=True)
    thread.start()
    try:
        with pytest.raises(BusError, match=f"127.0.0.1:{port} accepted the connection but did not answer"):
            open_bus({"interface": "socketcand", "channel": "can0", "port": port}, handshake_timeout_s=0.3)
    finally:
        for conn, _ in accepted:
            conn.close()
        server.close()


# -- item 8 across processes: lost master, next master; dead hub ---------------------------------
def drillbench(*args):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "bench.cli", *args], cwd=REPO, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


@pytest.fixture
def hub_and_drive(tmp_path):
    hub = start_hub_thread()
    cfg = tmp_path / "bus.toml"
    cfg.write_text(f'[bus]\ninterface = "socketcand"\nchannel = "can0"\nhost = "127.0.0.1"\nport = {hub.port}\n')
    drive = drillbench("emulate-drive", "--bus", str(cfg), "--plant", "rigid")
    line = drive.stdout.readline()
    assert "ready" in line, drive.stderr.read()
    yield hub, cfg, drive
    if drive.poll() is None:
        drive.send_signal(signal.SIGTERM)
        drive.communicate(timeout=10)
    hub.stop()


@pytest.mark.slow
@pytest.mark.realtime
def test_killed_master_process_the_drive_stops_the_motor_and_serves_the_next_master(hub_and_drive, tmp_path):
    from hil.run import hil_run

    hub, cfg, drive = hub_and_drive
    hub.wait_joined(1)                                    # the drive
    alone = hub.joined()
    out = tmp_path / "first"
    first = drillbench("hil", "--bus", str(cfg), "--duration", "30", "--out", str(out))
    deadline = time.monotonic() + 30
    live = []
    while time.monotonic() < deadline and (not live or live[0].read_text().count("\n") < 130):
        live = [out / "cycles.csv"] if (out / "cycles.csv").exists() else []   # written in place (run folder)
        time.sleep(0.05)
    assert live, first.communicate(timeout=5)[1]
    first.send_signal(signal.SIGKILL)                     # the master dies mid-run, spinning the rotor
    first.communicate(timeout=10)
    rows = live[0].read_text().splitlines()
    header = rows[0].split(",")
    # the last complete cycle (the last line may be half written) that had feedback: a cycle whose feedback
    # missed its deadline (a loaded host) logs empty cells
    complete = [dict(zip(header, r.split(","))) for r in rows[1:-1]]
    last = [c for c in complete if c.get("omega_1")][-1]
    assert float(last["omega_1"]) > 5.0
    # the hub drops the killed master when it reads the end of its connection; until then it counts it
    # (a count taken now, on a loaded host, included the dead client, and the next one never reached it)
    deadline = time.monotonic() + 10
    while hub.joined() > alone and time.monotonic() < deadline:
        time.sleep(0.01)
    assert hub.joined() == alone, "the hub kept the killed master's connection"
    master = RawMaster(open_bus(cfg))
    try:
        hub.wait_joined(alone + 1)                         # the hub's join delay passed
        deadline = time.monotonic() + 3.0                 # SYNC timeout 0.25 s + the ramp from about 30 rad/s
        while time.monotonic() < deadline and not (
                state_of(master.upload(0x6041)) == "FAULT" and abs(master.upload(0x606C, signed=True)) < 50):
            time.sleep(0.05)
        assert abs(master.upload(0x606C, signed=True) * VELOCITY_UNIT) < 0.05   # stopped by the drive itself
        assert state_of(master.upload(0x6041)) == "FAULT"
    finally:
        master.close()
    summary = hil_run(bus=cfg, duration_s=0.5, out_dir=tmp_path / "next", make_plots=False)
    assert summary["setup"]["stop"] is None and summary["timing"]["cycles"] >= 40
    assert drive.poll() is None


@pytest.mark.slow
@pytest.mark.realtime
def test_dead_hub_stops_the_drive_and_it_exits_with_one_clear_line(tmp_path):
    hub = drillbench("can-hub", "--port", "0")           # its own process, so that killing it closes its sockets
    drive = None
    try:
        port = int(hub.stdout.readline().split("127.0.0.1:")[1].split()[0])
        cfg = tmp_path / "bus.toml"
        cfg.write_text(f'[bus]\ninterface = "socketcand"\nchannel = "can0"\nport = {port}\n')
        drive = drillbench("emulate-drive", "--bus", str(cfg), "--plant", "rigid")
        assert "ready" in drive.stdout.readline(), drive.stderr.read()
        master = RawMaster(open_bus(cfg))
        try:
            time.sleep(0.1)
            master.heartbeat()
            master.bring_up()
            assert master.cycle(State402.CW_OPERATION_ENABLED, 250, n=20)[2] > 3.0
            master.heartbeat(False)
            hub.send_signal(signal.SIGKILL)
            _, stderr = drive.communicate(timeout=15)
        finally:
            master.close()
    finally:
        for process in (drive, hub):
            if process is not None and process.poll() is None:
                process.kill()
                process.communicate(timeout=10)
    assert drive.returncode == 1, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    assert re.search(r"CAN bus lost .*the drive stopped the motor \(0\.0[0-2] rad/s, state FAULT\)", lines[0]), lines[0]


def test_a_fault_whose_cause_stays_is_named_by_the_projects_master(rig):
    from hil.cia402 import CiA402Drive
    from hil.errors import DriveError

    _, drive, cfg = rig
    drive.inject_fault("test over-temperature", code=0x4310)     # the cause stays until cleared
    master = CiA402Drive(open_bus(cfg), RIG, bringup_timeout_s=0.5)
    try:
        with pytest.raises(DriveError, match=r"last state: FAULT\); it refused the fault reset: error code 0x4310"
                                             r" \(Temperature\), error register 0x09"):
            master.enable()
        drive.clear_fault_cause()
        master.bringup_timeout_s = 2.0
        assert master.enable().state == "OPERATION ENABLED"     # cause gone: the same master resets it
    finally:
        master.close()


# -- item 12 (master side): the project's stop sequence waits for the ramp -------------------------
@pytest.mark.realtime
def test_stop_sequence_disables_only_after_the_quick_stop_ramp_reached_standstill(tmp_path):
    from hil.run import hil_run

    cfg = {"interface": "virtual", "channel": f"conf-{uuid.uuid4().hex}"}
    listener = RawMaster(open_bus(cfg))               # only listens: records the whole stop on the bus

    def controller(t, fb):
        if t >= 0.3:
            raise KeyboardInterrupt                   # Ctrl-C while the rotor turns
        return 0.4

    try:
        summary = hil_run(bus=cfg, duration_s=2.0, out_dir=tmp_path / "run", plant="rigid",
                          controller=controller, make_plots=False)
    finally:
        listener.close()
    assert summary["setup"]["stop"]["reason"] == "interrupted"
    frames = listener.frames
    rpdos = [(i, struct.unpack("<Hh", d)[0]) for i, (_, cid, d) in enumerate(frames) if cid == 0x200 + NODE]
    last_enabled = max(i for i, cw in rpdos if cw == State402.CW_OPERATION_ENABLED)
    first_quick_stop = min(i for i, cw in rpdos if i > last_enabled and cw == State402.CW_QUICK_STOP)
    first_disable = min(i for i, cw in rpdos if i > last_enabled and cw == State402.CW_DISABLE_VOLTAGE)
    speeds = [struct.unpack("<Hhi", d)[2] * VELOCITY_UNIT for _, cid, d in frames[first_quick_stop:first_disable]
              if cid == 0x180 + NODE]
    assert speeds[0] > 10.0                           # 0.4 Nm for 0.3 s: about 26 rad/s
    assert abs(speeds[-1]) < 0.05                     # disable voltage only once the rotor stands
    # the ramp took about v / a of the drive's 0x6085 (100 rad/s^2), at the SYNC period
    assert len(speeds) >= speeds[0] / (100.0 * H)


def test_a_hub_that_goes_away_is_a_can_error_on_the_client_not_a_silent_spin():
    hub = start_hub_thread()
    bus = open_bus({"interface": "socketcand", "channel": "can0", "port": hub.port})
    try:
        assert bus.recv(0.1) is None                  # connected, nothing to read
        hub.stop()                                    # closes the clients' connections
        with pytest.raises(can.CanError, match="closed the connection|failed"):
            bus.recv(1.0)
        with pytest.raises(can.CanError, match="closed the connection|failed"):
            bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
    finally:
        bus.shutdown()
        hub.stop()
