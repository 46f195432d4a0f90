"""tether-env: tethered-subsatellite deployment and retrieval as Gymnasium environments.

Importing the package registers ``TetherDeploy-v0`` and ``TetherRetrieve-v0``.
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

# max_episode_steps = max_time_min / control_interval_min at the defaults (0.1 min).
_ENVS = {
    "TetherDeploy-v0": ("deploy", 2000),
    "TetherRetrieve-v0": ("retrieve", 3000),
}

for _id, (_scenario, _steps) in _ENVS.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point="tether_env.envs.tether:TetherEnv",
            vector_entry_point="tether_env.envs.tether_vector:TetherVectorEnv",
            max_episode_steps=_steps,
            kwargs={"scenario": _scenario},
        )
