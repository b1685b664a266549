"""A simulated fleet speaking real MAVLink 2 on loopback (see docs/sitl.md).

``Fleet`` runs K ArduCopter-like vehicles behind one UDP socket; ``parse_faults``
reads a fault-injection spec. The scripted pilot and the planner flight that drive it
from the ground side live in ``ground/`` (ground/pilot.py, ground/planner_flight.py).
"""
from wire.ids import CopterMode
from wire.signing import load_key

from .fleet import Fleet
from .faults import parse_faults, LinkFaultSpec
from .vehicle import VehicleConfig

__all__ = ["Fleet", "load_key", "parse_faults", "LinkFaultSpec", "VehicleConfig", "CopterMode"]
