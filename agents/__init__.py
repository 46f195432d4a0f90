"""Policies for tether-env: the mission-function baseline, a classical reference, and helpers for
learned (SB3) policies in :mod:`agents.learned`."""

from agents.length_rate import LengthRatePolicy
from agents.mission_function import MissionFunctionPolicy, find_task_params

__all__ = ["LengthRatePolicy", "MissionFunctionPolicy", "find_task_params"]
