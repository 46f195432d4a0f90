"""Policies for tether-env: the mission-function baseline and helpers for learned policies."""

from agents.mission_function import MissionFunctionPolicy, find_task_params

__all__ = ["MissionFunctionPolicy", "find_task_params"]
