"""The fleet and K onboard agents in one process, on one manual clock, step by step.

No threads and no wall clock: an in-memory network (sitl_bridge/memnet.py) carries the
datagrams, one ``ManualClock`` is the wall clock of the fleet and of every agent's link,
and :class:`SimFlight` advances it by ``dt`` and runs the fleet's scheduler pass and each
agent's tick in a fixed order. The same flight therefore gives the same decisions every
time, as fast as the CPU allows (docs/onboard.md, "Simulated time"). ``modn fly`` uses it
through ``fly_mission(..., simulated=True)``; the tests use it directly.

    flight = SimFlight(runtimes, log_dir=tmp_path)
    summaries, truth, records = flight.run(sim_s=200)
"""
from __future__ import annotations

import json
from pathlib import Path

from mission import Missions, Scenario, sample_missions
from onboard.clock import SimClock as OnboardClock
from onboard.link import Link
from onboard.log import DecisionLog
from onboard.loop import Agent, AgentConfig
from sitl_bridge.clock import ManualClock
from sitl_bridge.fleet import Fleet
from sitl_bridge.memnet import MemoryNet

FLEET_ADDRESS = ("127.0.0.1", 5760)  # in the memory network only; no real port is bound
#: drone k's companion listens at COMPANION_BASE_PORT + k of the memory network
COMPANION_BASE_PORT = 14551


def memory_link(net: MemoryNet, clock: ManualClock, drone: int, n: int, speed: float,
                signing_key: bytes | None = None) -> Link:
    """An onboard Link whose socket is a memory endpoint and whose wall clock is ``clock``."""
    address = ("127.0.0.1", COMPANION_BASE_PORT + drone)
    return Link(drone, n, f"udpin:{address[0]}:{address[1]}", signing_key=signing_key,
                clock=OnboardClock(speed, source=clock), sock=net.endpoint(address))


def drain(link: Link) -> int:
    """Feed every datagram waiting for ``link`` to it (what Link.poll does with a real socket)."""
    frames = 0
    while True:
        try:
            data, addr = link.sock.recvfrom(65535)
        except BlockingIOError:
            return frames
        frames += link.feed(data, addr)


class SimFlight:
    """A fleet and one Agent per runtime, on one manual clock.

    ``fleet_scenario`` (default: the runtimes') and ``missions`` (default: seed 0's) are what
    the fleet flies; ``faults``/``signing_key`` as for Fleet; ``dt`` is the manual clock's
    step in simulated seconds (speed 1: the manual wall clock *is* simulated time).
    ``runtimes`` may be empty (a fleet alone, with ``fleet_scenario``); ``listeners`` are
    extra memory endpoints the fleet sends to, in ``flight.listeners``.
    """

    def __init__(self, runtimes, *, log_dir: str | Path | None = None, config: AgentConfig | None = None,
                 configs: list[AgentConfig] | None = None, fleet_scenario: Scenario | None = None,
                 missions: Missions | None = None, faults=None, signing_key: bytes | None = None,
                 dt: float = 0.05, speed: float = 1.0, seed: int = 0,
                 listeners: list[tuple[str, int]] = (), **fleet_kw) -> None:
        if not runtimes and fleet_scenario is None:
            raise ValueError("a flight without agents needs fleet_scenario")
        fs = fleet_scenario or runtimes[0].scenario
        s = runtimes[0].scenario if runtimes else fs
        self.clock, self.net, self.dt = ManualClock(), MemoryNet(), dt
        self.links = [memory_link(self.net, self.clock, k, s.n_drones, speed, signing_key) for k in range(len(runtimes))]
        # other receivers of everything the fleet sends (a ground station, a raw listener in a test)
        self.listeners = [self.net.endpoint(a) for a in listeners]
        self.log_paths = [None if log_dir is None else Path(log_dir) / f"drone{k}.jsonl" for k in range(len(runtimes))]
        self.logs = [DecisionLog(None if p is None else str(p)) for p in self.log_paths]
        configs = configs or [config or AgentConfig(max_steps=6)] * len(runtimes)
        self.agents = [Agent(rt, k, self.links[k], self.logs[k], configs[k]) for k, rt in enumerate(runtimes)]
        self.fleet = Fleet(fs, missions if missions is not None else sample_missions(fs, 1, seed), seed=seed,
                           speed=speed, outs=[l.address for l in self.links] + [e.address for e in self.listeners],
                           faults=faults, signing_key=signing_key, **fleet_kw)
        self.fleet.start(source=self.clock, sock=self.net.endpoint(FLEET_ADDRESS))
        self.summaries: list[dict | None] = [None] * len(self.agents)
        self.hooks: list = []  # called as hook(flight) once per step, before the agents run

    def now(self) -> float:
        return self.fleet.now()

    def step(self) -> None:
        """Advance the clock by dt; the fleet's pass, each agent's read and tick, the fleet again
        (so commands sent this instant are handled at this instant, as on a fast loopback)."""
        self.clock.advance(self.dt)
        self.fleet.pump()
        for hook in self.hooks:
            hook(self)
        for k, agent in enumerate(self.agents):
            drain(self.links[k])
            if self.summaries[k] is None:
                agent.tick()
                if agent.finished:
                    self.summaries[k] = agent.finish()
        self.fleet.pump()

    def run_until(self, cond, sim_s: float) -> bool:
        """Step until ``cond()`` holds or ``sim_s`` more simulated seconds have passed."""
        end = self.now() + sim_s
        while not cond():
            if self.now() >= end:
                return False
            self.step()
        return True

    def run(self, sim_s: float = 300.0, settle_s: float = 5.0):
        """Fly until every agent is done (or ``sim_s``), let the fleet record the touch-downs,
        stop. Returns (summaries, the fleet's ground truth, the log records per drone)."""
        try:
            self.run_until(lambda: all(sm is not None for sm in self.summaries), sim_s)
            self.run_until(lambda: all(v.landed for v in self.fleet.vehicles), settle_s)
            for k, agent in enumerate(self.agents):  # still flying at the end: summarize as it stands
                if self.summaries[k] is None:
                    self.summaries[k] = agent.finish()
        finally:
            truth = self.close()
        return self.summaries, truth, self.records()

    def close(self) -> dict:
        truth = self.fleet.stop()
        for link, log in zip(self.links, self.logs):
            link.close()
            log.close()
        return truth

    def records(self) -> list[list[dict]]:
        return [[json.loads(line) for line in open(p)] if p is not None and p.exists() else []
                for p in self.log_paths]
