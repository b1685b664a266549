"""The settings of one flight of the whole fleet on one machine (`modn fly`, ``fly_mission``),
declared once (mission/settings.py): flags, --help, checks and the flags table in
docs/onboard.md come from here. What the companions get (--max-steps, --margin) is the
companion's own declaration (onboard/settings.py), passed on unchanged.

A new `modn fly` setting is a new field here.
"""
from __future__ import annotations

from dataclasses import dataclass

from mission.settings import same_as, setting, speed_setting, validate
from onboard.settings import AgentConfig
from sitl_bridge.settings import SitlRun

#: the ways `modn fly` links the companions (docs/onboard.md, "Links"): each on its own vehicle's
#: endpoint (udp, tcp, serial) plus the fleet network, or all on the fleet's one radio network
LINKS = ("udp", "tcp", "serial", "radio")
#: wall seconds a flight needs beyond its simulated time: the agents' start-up, the fleet's stop
STARTUP_S = 10.0


@dataclass(frozen=True)
class FlySettings:
    """One mission flown by the simulated fleet and K companion processes (or, ``simulated``,
    K agents in this process on one manual clock, ground/simflight.py)."""

    seed: int = same_as(SitlRun, "seed", doc="seed the mission is drawn from")
    speed: float = speed_setting(10.0, "simulated time runs this many times faster than the wall clock")
    faults: str | None = setting(None, "fault injection on the radio links, e.g. 'drop=20' or '2:blackout=60-70' "
                                       "(see `modn sitl --help`)", metavar="SPEC", none_means="none")
    max_steps: int | None = same_as(AgentConfig, "max_steps")
    margin: float | None = same_as(AgentConfig, "margin")
    timeout_s: float | None = setting(None, "wall-clock limit for the whole flight", flag="--timeout",
                                      metavar="SECONDS", unit="wall s", low=STARTUP_S, high=1e7,
                                      why="the companions' start-up alone takes seconds",
                                      none_means="from the step cap and the speed")
    link: str = setting("udp", "how each companion reaches its vehicle: its own endpoint over udp, tcp or serial "
                               "(pseudo-terminals) plus the fleet network; or radio: all on the fleet's one network "
                               "(docs/onboard.md, \"Links\")", choices=LINKS)
    simulated: bool = setting(False, "the agents in this process on one manual clock (deterministic)", cli=False)

    def __post_init__(self) -> None:
        validate(self)
