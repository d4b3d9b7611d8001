"""Gymnasium ids of the built-in envs: ``gymnasium.make("sprl/Maze-v0")`` after importing sprl_envs.

Each id names its env class by an entry-point string, so registering imports nothing heavy
(no MuJoCo, no Box2D): the env module is imported by ``gymnasium.make``. The horizons are the
paper's (the ``horizon`` of each env plugin, checked by the tests); gymnasium adds the
``TimeLimit`` that truncates there. Module-qualified ids (``"sprl_envs:sprl/Maze-v0"``) work
too: gymnasium imports ``sprl_envs`` first, which registers them.
"""

from __future__ import annotations

from dataclasses import dataclass

NAMESPACE = "sprl"


@dataclass(frozen=True)
class EnvId:
    """One registered env: its gymnasium id, entry point, horizon and sprl plugin name."""

    id: str
    entry_point: str
    max_episode_steps: int
    plugin: str


ENV_IDS: tuple[EnvId, ...] = (
    EnvId("sprl/PointMass-v0", "sprl_envs.point_mass:PointMassEnv", 100, "point_mass"),
    EnvId("sprl/Maze-v0", "sprl_envs.maze:MazeEnv", 200, "maze"),
    EnvId("sprl/PickAndPlace-v0", "sprl_envs.pick_and_place:PickAndPlaceEnv", 50, "pick_and_place"),
    EnvId("sprl/StumpTracks-v0", "sprl_envs.stump_tracks:StumpTracksEnv", 2000, "stump_tracks"),
)


def register_envs() -> None:
    """Register every id once (a second import, or a reload, leaves the registry as it is)."""
    from gymnasium.envs.registration import register, registry

    for env in ENV_IDS:
        if env.id not in registry:
            register(
                id=env.id, entry_point=env.entry_point, max_episode_steps=env.max_episode_steps
            )
