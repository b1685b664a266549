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
from onboard.fleetlink import FleetLink
from onboard.loop import Agent, AgentConfig
from sitl_bridge.clock import ManualClock
from sitl_bridge.endpoints import FleetNetwork, UdpEndpoint, VehicleRouter
from sitl_bridge.fleet import Fleet
from sitl_bridge.memnet import MemoryNet
from wire.address import companion_port
from wire.tlog import TlogWriter

FLEET_ADDRESS = ("127.0.0.1", 5760)  # in the memory network only; no real port is bound
# drone k's companion listens at wire.address.companion_port(k) of the memory network, as on loopback
ROUTER_ADDRESS = ("127.0.0.1", 5761)
HUB_ADDRESS = ("127.0.0.1", 5762)
#: the Unix time a simulated flight's tlogs count from (a fixed instant: the same flight, the same files)
SIM_EPOCH_UNIX = 1_767_225_600.0  # 2026-01-01 00:00 UTC


class _SendTo:
    """A memory socket that always sends to one address (a ``udpout:`` link on the memory network)."""

    stream = False

    def __init__(self, sock, dest) -> None:
        self.sock, self.dest = sock, tuple(dest)

    def sendto(self, data: bytes, _addr=None) -> int:
        return self.sock.sendto(data, self.dest)

    def recvfrom(self, n: int = 65535):
        return self.sock.recvfrom(n)

    def getsockname(self):
        return self.sock.getsockname()

    def close(self) -> None:
        self.sock.close()


def memory_link(net: MemoryNet, clock: ManualClock, drone: int, n: int, speed: float,
                signing_key: bytes | None = None) -> Link:
    """An onboard Link whose socket is a memory endpoint and whose wall clock is ``clock``:
    drone k's companion at ``companion_port(k)``, or (a second companion for the same drone,
    as the one-brain tests start) the next port of the memory network that is free."""
    port = companion_port(drone)
    while ("127.0.0.1", port) in net.queues:
        port += 1000
    address = ("127.0.0.1", port)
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
                 listeners: list[tuple[str, int]] = (), links: str = "radio", tlogs: bool = False,
                 **fleet_kw) -> None:
        """``links``: "radio" = every companion on the fleet's one radio network (``--connect``);
        "vehicle" = each companion on its own vehicle's endpoint plus the fleet network
        (``--autopilot`` + ``--fleet``, sitl_bridge/endpoints.py). ``tlogs``: write drone{k}.tlog
        and fleet.tlog into ``log_dir``."""
        if not runtimes and fleet_scenario is None:
            raise ValueError("a flight without agents needs fleet_scenario")
        if links not in ("radio", "vehicle"):
            raise ValueError(f"links must be 'radio' or 'vehicle', got {links!r}")
        fs = fleet_scenario or runtimes[0].scenario
        s = runtimes[0].scenario if runtimes else fs
        self.clock, self.net, self.dt = ManualClock(), MemoryNet(), dt
        self.mode = links
        self.missions = missions if missions is not None else sample_missions(fs, 1, seed)
        self.tlogs = []
        if links == "radio":
            self.links = [memory_link(self.net, self.clock, k, s.n_drones, speed, signing_key)
                          for k in range(len(runtimes))]
        else:
            if tlogs and log_dir is not None:
                self.tlogs = [TlogWriter(Path(log_dir) / f"drone{k}.tlog", offset_s=SIM_EPOCH_UNIX)
                              for k in range(len(runtimes))]
            self.links = [self._vehicle_link(k, s, speed, signing_key) for k in range(len(runtimes))]
        # other receivers of everything the fleet sends (a ground station, a raw listener in a test)
        self.listeners = [self.net.endpoint(a) for a in listeners]
        self.log_paths = [None if log_dir is None else Path(log_dir) / f"drone{k}.jsonl" for k in range(len(runtimes))]
        self.logs = [DecisionLog(None if p is None else str(p)) for p in self.log_paths]
        configs = configs or [config or AgentConfig(max_steps=6)] * len(runtimes)
        self.fleet_links = [] if links == "radio" else [self._fleet_link(k, s) for k in range(len(runtimes))]
        self.agents = [Agent(rt, k, self.links[k], self.logs[k], configs[k],
                             fleet=self.fleet_links[k] if self.fleet_links else None) for k, rt in enumerate(runtimes)]
        self.router = self.hub = None
        outs = [l.address for l in self.links] if links == "radio" else [ROUTER_ADDRESS]
        self.fleet = Fleet(fs, self.missions, seed=seed,
                           speed=speed, outs=outs + [e.address for e in self.listeners],
                           faults=faults, signing_key=signing_key, **fleet_kw)
        self.fleet.start(source=self.clock, sock=self.net.endpoint(FLEET_ADDRESS))
        if links == "vehicle":
            self.fleet_tlog = None
            if tlogs and log_dir is not None:
                self.fleet_tlog = TlogWriter(Path(log_dir) / "fleet.tlog", offset_s=SIM_EPOCH_UNIX)
            now = self.fleet.now
            endpoints = [UdpEndpoint(to=self.links[k].address, sock=self.net.endpoint(("127.0.0.2", 6000 + k)))
                         for k in range(fs.n_drones)]
            self.router = VehicleRouter(FLEET_ADDRESS, endpoints, sock=self.net.endpoint(ROUTER_ADDRESS),
                                        tlog=self.fleet_tlog, now=now)
            self.hub = FleetNetwork(sock=self.net.endpoint(HUB_ADDRESS), tlog=self.fleet_tlog, now=now)
        self.summaries: list[dict | None] = [None] * len(self.agents)
        self.hooks: list = []  # called as hook(flight) once per step, before the agents run

    def _vehicle_link(self, k: int, s: Scenario, speed: float, signing_key) -> Link:
        """Drone k's companion on its own vehicle's endpoint (a udpin link on the memory network)."""
        tlog = self.tlogs[k] if self.tlogs else None
        # addresses of the memory network only: never taken from a real socket, whose port the
        # OS may hand out again to the next one (two links on one memory address)
        address = ("127.0.0.3", 7000 + k)
        return Link(k, s.n_drones, f"udpin:{address[0]}:{address[1]}", signing_key=signing_key,
                    clock=OnboardClock(speed, source=self.clock), own_only=True, flag="--autopilot", tlog=tlog,
                    sock=self.net.endpoint(address))

    def _fleet_link(self, k: int, s: Scenario) -> FleetLink:
        m = self.missions
        fl = FleetLink(k, s, "udpout:127.0.0.1:9", self.links[k], m.task_xy[0], m.lengths[0],
                       tlog=self.tlogs[k] if self.tlogs else None)
        fl.sock.close()  # the memory network carries it instead (an address of its own, as above)
        fl.sock = _SendTo(self.net.endpoint(("127.0.0.4", 7000 + k)), HUB_ADDRESS)
        return fl

    def now(self) -> float:
        return self.fleet.now()

    def _route(self) -> None:
        if self.router is not None:
            self.hub.pump()
            self.router.pump()

    def step(self) -> None:
        """Advance the clock by dt; the fleet's pass, each agent's read and tick, the fleet again
        (so commands sent this instant are handled at this instant, as on a fast loopback)."""
        self.clock.advance(self.dt)
        self.fleet.pump()
        self._route()
        for hook in self.hooks:
            hook(self)
        for k, agent in enumerate(self.agents):
            drain(self.links[k])
            if self.fleet_links:
                drain(self.fleet_links[k])
            if self.summaries[k] is None:
                agent.tick()
                if agent.finished:
                    self.summaries[k] = agent.finish()
        self._route()
        self.fleet.pump()
        self._route()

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
        for fl in self.fleet_links:
            fl.close()
        for w in self.tlogs + ([self.fleet_tlog] if getattr(self, "fleet_tlog", None) else []):
            w.close()
        return truth

    def records(self) -> list[list[dict]]:
        return [[json.loads(line) for line in open(p)] if p is not None and p.exists() else []
                for p in self.log_paths]
