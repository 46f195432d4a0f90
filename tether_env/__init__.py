"""tether-env: tethered-subsatellite deployment and retrieval as Gymnasium environments.

Importing the package registers ``TetherDeploy-v0`` and ``TetherRetrieve-v0``.
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

# No max_episode_steps: the env truncates itself at max_time_min (ceil(max_time_min /
# control_interval_min) steps), so the episode length follows those kwargs through gymnasium.make,
# gymnasium.make_vec and tether_env.sb3.make_vec_env. An explicit max_episode_steps still applies.
_ENVS = {
    "TetherDeploy-v0": "deploy",
    "TetherRetrieve-v0": "retrieve",
}

for _id, _scenario in _ENVS.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point="tether_env.envs.tether:TetherEnv",
            vector_entry_point="tether_env.envs.tether_vector:TetherVectorEnv",
            kwargs={"scenario": _scenario},
        )


def env_scenario(env_id: str) -> str:
    """``"deploy"`` or ``"retrieve"``: the scenario of a registered tether env id (its ``scenario`` kwarg)."""
    from gymnasium import spec

    return spec(env_id).kwargs.get("scenario", "deploy")
