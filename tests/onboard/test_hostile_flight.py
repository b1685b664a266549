"""Time limits that match the world, and a summary that tells the truth (docs/reliability.md,
"What a fault leads to"): when its vehicle falls silent an agent gives up after a bound
derived from the vehicle's own link-failsafe timers, not after minutes; after landing the
summary reports the vehicle disarmed."""
from __future__ import annotations

import pytest

from onboard.loop import AgentConfig
from onboard.runtime import load_bundle
from support.simflight import SimFlight


@pytest.fixture(scope="module")
def rts(untrained_bundle):
    path = untrained_bundle("tiny", seed=3).path
    return [load_bundle(path, drone=k) for k in range(2)]


def test_a_silent_vehicle_is_given_up_after_its_own_failsafe_timers(tmp_path, rts):
    """The issue's example: the fleet dies (every vehicle mutes at 30 s) and the agents took
    return_timeout_s (600 simulated s) to give up."""
    cfg = AgentConfig(max_steps=200)
    flight = SimFlight(rts, log_dir=tmp_path, config=cfg, faults="mute=30")
    try:
        done = flight.run_until(lambda: all(a.finished for a in flight.agents), 120.0)
        assert done, [a.phase for a in flight.agents]
        for a in flight.agents:
            sm = a.summary()
            assert sm["phase"] == "aborted" and "vehicle silent" in sm["reason"], sm
            assert a.link_lost_s == cfg.heartbeat_timeout_s + cfg.vehicle_fs_timeout_s + cfg.vehicle_fs_loiter_s
            # silent from 30 s: heartbeat timeout -> failsafe -> hold one step -> return -> the bound
            assert sm["sim_time_s"] <= 30 + a.link_lost_s + a.hold_s + 1.0, sm["sim_time_s"]
            assert sm["armed"] is None  # its last word is stale: unknown, not "true"
        # and the vehicles really did go home on their own failsafe
        assert flight.run_until(lambda: all(v.landed for v in flight.fleet.vehicles), 300.0)
    finally:
        flight.close()


def test_the_summary_says_disarmed_after_landing(tmp_path, rts):
    summaries, truth, records = SimFlight(rts, log_dir=tmp_path, config=AgentConfig(max_steps=6)).run()
    for sm in summaries:
        assert sm["ok"] and sm["phase"] == "done", sm
        assert sm["armed"] is False
        assert sm["one_brain"] == {"conflict": None, "evidence": {}}


def test_lossy_duplicating_reordering_links_never_look_like_a_second_brain(tmp_path, rts):
    faults = "drop=20;dup=20;reorder=20,reorder_s=0.5;delay=0.3"
    summaries, truth, records = SimFlight(rts, log_dir=tmp_path, config=AgentConfig(max_steps=30),
                                          faults=faults).run(sim_s=400)
    for sm in summaries:
        assert sm["one_brain"]["conflict"] is None, sm
        assert sm["link"].get("tx_ping", 0) > 5 and sm["link"].get("rx_ping", 0) > 5  # the probe ran
