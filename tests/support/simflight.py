"""The fleet and K onboard agents on one manual clock, for tests (ground/simflight.py has
the machinery; this module is what tests import, so sitl and onboard tests share it).

    from support.simflight import SimFlight
    summaries, truth, records = SimFlight(runtimes, log_dir=tmp_path, faults="drop=5").run()

``flight.hooks`` take ``hook(flight)`` once per step (inject noise with
``flight.net.inject(data, link.address)``); ``flight.run_until(cond, sim_s)`` steps until
a condition holds, for tests that look at the fleet mid-flight.
"""
from __future__ import annotations

from ground.simflight import FLEET_ADDRESS, SimFlight, drain, memory_link
from sitl_bridge.clock import ManualClock
from sitl_bridge.memnet import MemoryNet, MemorySocket

__all__ = ["FLEET_ADDRESS", "ManualClock", "MemoryNet", "MemorySocket", "SimFlight", "drain", "memory_link"]
