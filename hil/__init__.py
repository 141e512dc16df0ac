"""Hardware-in-the-loop over CAN: bus, drive protocols, emulated rig drive, safety, real-time loop.

Layers (each knows only the one below, like python-can / canopen):
``bus`` (python-can Bus from a config) -> ``drive`` (abstract Drive; ``cia402`` implements it over
CANopen) -> ``safety`` (torque clamp, rate limit, watchdog, quick stop) -> ``realtime`` (the
SYNC-paced loop with a pluggable controller) -> ``run`` (``drillbench hil``).
"""
