"""Gymnasium environments of tether-env."""

from tether_env.envs.tether import TetherEnv

__all__ = ["TetherEnv"]
