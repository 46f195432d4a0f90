"""The missions: the ranges, the paper's case, seeded draws and the start half-widths of each set."""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from agents.rate_tracking import in_region
from tether_env import env_scenario
from tether_env.envs.core import MISSION_RANGES_KM, TaskParams, make_params


def paper_case(scenario: str) -> tuple[float, float]:
    """The paper's (l0_km, lm_km) of ``"deploy"`` or ``"retrieve"``."""
    return (1.0, 100.0) if scenario == "deploy" else (100.0, 1.0)


def draw_missions(scenario: str, n: int, seed: int, l0_min_km: float = 0.0,
                  region: tuple | None = None) -> list[tuple[float, float]]:
    """``n`` (l0_km, lm_km) pairs, log-uniform in the ranges; the paper's case first. With
    ``l0_min_km`` > 0 (a gain-schedule entry) l0 is drawn from ``[max(l0_min_km, lo), hi]``; with
    ``region = ((l0_lo, l0_hi), (lm_lo, lm_hi))`` (a gain region) both are drawn from the region's
    box. The paper's case is left out unless it lies in what is drawn from."""
    rng = np.random.default_rng(seed)
    r = MISSION_RANGES_KM[scenario]
    paper = paper_case(scenario)
    (l0_lo, l0_hi), (lm_lo, lm_hi) = region if region is not None else ((max(l0_min_km, r["l0_km"][0]), r["l0_km"][1]),
                                                                          r["lm_km"])
    out = [paper] if n > 0 and in_region(((l0_lo, l0_hi), (lm_lo, lm_hi)), *paper) else []
    while len(out) < n:
        l0 = math.exp(rng.uniform(math.log(l0_lo), math.log(l0_hi)))
        lm = math.exp(rng.uniform(math.log(lm_lo), math.log(lm_hi)))
        out.append((l0, lm))
    return out


def parse_region(text: str, scenario: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """``"L0LO:L0HI,LMLO:LMHI"`` (km) -> a gain region inside the scenario's mission ranges."""
    from agents.rate_tracking import check_region

    try:
        a, b = text.split(",")
        box = check_region([float(v) for v in a.split(":")], [float(v) for v in b.split(":")])
    except ValueError as e:
        raise ValueError(f"--region must be L0LO:L0HI,LMLO:LMHI in km with low < high, got {text!r} ({e})") from None
    r = MISSION_RANGES_KM[scenario]
    for (lo, hi), key in zip(box, ("l0_km", "lm_km")):
        if lo < r[key][0] or hi > r[key][1]:
            raise ValueError(f"--region {key} [{lo:g}, {hi:g}] must lie in the {scenario} range {list(r[key])}")
    return box


def family_params(scenario: str, randomize: dict | None = None, max_time_min: float | None = None) -> TaskParams:
    """The env's family of missions over the mission ranges (the rule sets box, limits and tension);
    ``max_time_min`` cuts the episodes earlier than the scenario's limit."""
    r = MISSION_RANGES_KM[scenario]
    return make_params(scenario, l0_range_km=r["l0_km"], lm_range_km=r["lm_km"], randomize=randomize,
                       max_time_min=max_time_min)


def training_set(scenario: str, n_missions: int, seed: int, l0_min_km: float = 0.0,
                 region: tuple | None = None) -> tuple[list[tuple[float, float]], dict]:
    """The tuning missions and the reset half-widths: those of the comparison's mission set
    (:func:`agents.evaluation.missions.mission_randomize`), on the training seeds."""
    from agents.evaluation.missions import MISSION_RANGES, mission_randomize

    missions = draw_missions(scenario, n_missions, seed, l0_min_km, region)
    env_id = "TetherDeploy-v0" if scenario == "deploy" else "TetherRetrieve-v0"
    rand = mission_randomize(env_id, MISSION_RANGES[scenario])
    return missions, rand


#: Start half-widths of the paper-case tuning episodes: those of the randomized evaluation set
#: (agents.evaluation.missions.EVAL_RANDOMIZE), drawn on the training seeds. Retrieving, ``l_km``
#: is 9.9, not 10: the family's corner mission (20 km) refuses a 10-km width.
PAPER_RANDOMIZE = {
    "deploy": {"l_km": 0.1, "ldot_km_per_min": 0.3, "theta_deg": 5.0, "thetadot_deg_per_min": 0.5,
               "phi_deg": 5.0, "phidot_deg_per_min": 5.0},
    "retrieve": {"l_km": 9.9, "ldot_km_per_min": 0.05, "theta_deg": 5.0, "thetadot_deg_per_min": 0.5,
                 "phi_deg": 5.0, "phidot_deg_per_min": 0.5},
}


#: Half-widths of the uniform perturbations of the randomized evaluation episodes (all but the
#: first, which is the paper's exact case). Deployment keeps ldot0 (15.6 km/min) and phidot0
#: (286 deg/min) near the paper's values; retrieval starts near rest at 100 km. ``l_km`` is
#: 10 % of the paper's l0 and is rescaled to 10 % of another mission's l0 (see scenario_set).
EVAL_RANDOMIZE: dict[str, dict[str, float]] = {
    "deploy": {
        "l_km": 0.1,  # +-10 % of l0 = 1 km
        "ldot_km_per_min": 0.3,  # +-2 % of 15.6 km/min
        "theta_deg": 5.0,
        "thetadot_deg_per_min": 0.5,
        "phi_deg": 5.0,
        "phidot_deg_per_min": 5.0,  # +-1.7 % of 286 deg/min
    },
    "retrieve": {
        "l_km": 10.0,  # +-10 % of l0 = 100 km
        "ldot_km_per_min": 0.05,
        "theta_deg": 5.0,
        "thetadot_deg_per_min": 0.5,
        "phi_deg": 5.0,
        "phidot_deg_per_min": 0.5,
    },
}


def strip_render_mode(env_kwargs: Mapping[str, Any] | None) -> dict[str, Any]:
    return {k: v for k, v in (env_kwargs or {}).items() if k != "render_mode"}


def eval_randomize(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> dict[str, float]:
    """:data:`EVAL_RANDOMIZE` for the env's scenario, with ``l_km`` scaled by ``l0_km / paper l0``."""
    sc = env_scenario(env_id)
    widths = dict(EVAL_RANDOMIZE[sc])
    kw = strip_render_mode(env_kwargs)
    if "l0_km" in kw:
        paper_l0 = make_params(sc).l0_km
        widths["l_km"] = widths["l_km"] * make_params(sc, **{k: v for k, v in kw.items() if k != "randomize"}).l0_km / paper_l0
    return widths


#: The mission ranges (log-uniform draws by the env: ``l0_range_km`` / ``lm_range_km``).
MISSION_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    sc: {"l0_range_km": r["l0_km"], "lm_range_km": r["lm_km"]} for sc, r in MISSION_RANGES_KM.items()
}


def mission_randomize(env_id: str, ranges: Mapping[str, tuple[float, float]]) -> dict[str, float]:
    """Start half-widths of the mission set: :data:`EVAL_RANDOMIZE`, with ``l_km`` scaled to the
    shortest start length of the range (10 % of it), so that every mission of the range can take them."""
    sc = env_scenario(env_id)
    widths = dict(EVAL_RANDOMIZE[sc])
    widths["l_km"] *= float(ranges["l0_range_km"][0]) / make_params(sc).l0_km
    return widths
