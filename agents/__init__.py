"""Policies for tether-env: the paper's mission-function baseline, the classical laws, and loading
of learned policies.

* the laws: :class:`MissionFunctionPolicy` (the paper's), :class:`LengthRatePolicy` (a reference) and
  :class:`RateTrackingPolicy` (the tuned law, gains :class:`RateTrackingGains`);
* :class:`GainSelectorPolicy`: the tuned law with a learned choice of gains per mission;
* :func:`load_pretrained`: the recommended policy of an env id; :func:`load_policy`: any run dir.

Learned SB3 policies need the ``train`` extra (torch, Stable-Baselines3) when they load.
Evaluation is :mod:`agents.evaluation`; training and the command lines are :mod:`agents.harness`.
"""

from agents.gain_selector import GainSelectorPolicy
from agents.length_rate import LengthRatePolicy
from agents.loading import load_policy, load_pretrained
from agents.mission_function import MissionFunctionPolicy, find_task_params
from agents.rate_tracking import RateTrackingGains, RateTrackingPolicy

__all__ = ["GainSelectorPolicy", "LengthRatePolicy", "MissionFunctionPolicy", "RateTrackingGains", "RateTrackingPolicy",
           "find_task_params", "load_policy", "load_pretrained"]
