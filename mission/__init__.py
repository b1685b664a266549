"""modn's domain: the mission world every other part calls (numpy only).

Scenario and presets, the grid and its 10 actions, the energy model, the vectorised
environment with both reward modes, the one state encoder, and the safety rules.
"""
from .grid import Action, N_ACTIONS, DISPLACEMENT, action_table
from .scenario import Scenario
from .missions import Missions, sample_missions
from .energy import step_energy
from .env import MissionEnv
from .encoder import encode, layout, obs_size, obs_bounds
from .safety import action_mask
from . import presets

__all__ = [
    "Action", "N_ACTIONS", "DISPLACEMENT", "action_table", "Scenario", "Missions", "sample_missions",
    "MissionEnv", "step_energy", "encode", "layout", "obs_size", "obs_bounds", "action_mask", "presets",
]
