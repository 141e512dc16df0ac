"""Helpers the HIL, campaign and live-view tests share: a frame recorder on a python-can bus, the live
view's address as a ``drillbench ... --view`` process prints it, and a stall of the whole process."""

from __future__ import annotations

import contextlib
import re
import sys
import time
import uuid

import can

from hil.bus import open_bus


class FrameRecorder(can.Listener):
    """Every frame on the bus, in order: ``frames`` [(arbitration id, data bytes)], ``ids`` the ids alone."""

    def __init__(self):
        self.frames = []

    def on_message_received(self, msg):
        self.frames.append((msg.arbitration_id, bytes(msg.data)))

    @property
    def ids(self) -> list:
        return [cid for cid, _ in self.frames]


@contextlib.contextmanager
def recorded_virtual_bus():
    """A fresh python-can virtual channel with a ``FrameRecorder`` on it: yields (bus config, recorder)."""
    cfg = {"interface": "virtual", "channel": f"t-{uuid.uuid4().hex}"}
    bus = open_bus(cfg)
    recorder = FrameRecorder()
    notifier = can.Notifier(bus, [recorder], timeout=0.05)   # stop() waits for a receive timeout
    try:
        yield cfg, recorder
    finally:
        notifier.stop()
        bus.shutdown()


def live_view_url(proc, command: str) -> str:
    """Read ``proc``'s stderr up to the line ``drillbench COMMAND: live view at URL``; the URL."""
    while True:
        line = proc.stderr.readline()
        assert line, f"drillbench {command} ended without printing the live view's address"
        found = re.search(r"live view at (http://127\.0\.0\.1:\d+/)", line)
        if found:
            return found.group(1)


def hold_the_gil(seconds: float) -> None:
    """Stop every other thread of this process for ``seconds``, as a full garbage collection does: a
    pure-Python busy loop with the interpreter's switch interval longer than the loop."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(seconds + 1.0)
    try:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            pass
    finally:
        sys.setswitchinterval(previous)
