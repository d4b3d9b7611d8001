"""Built-in sprl environments (point_mass, maze, pick_and_place, stump_tracks).

Importing the package registers their gymnasium ids (``sprl/PointMass-v0``, ``sprl/Maze-v0``,
``sprl/PickAndPlace-v0``, ``sprl/StumpTracks-v0``) and nothing heavier; docs/envs.md
describes them.
"""

from sprl_envs._headless import default_mujoco_gl
from sprl_envs._registration import ENV_IDS, register_envs

default_mujoco_gl()
register_envs()

__all__ = ["ENV_IDS", "register_envs"]
