"""The tuned rate-tracking law (agents.rate_tracking) and the stopping-tension rule of the missions."""

import math

import gymnasium as gym
import numpy as np
import pytest

import tether_env  # noqa: F401
from agents.evaluation.missions import PAPER_RANDOMIZE, draw_missions, training_set
from agents.evaluation.rollout import run_law, run_policy
from agents.evaluation.scores import FAIL_EXTRA_MIN, score
from agents.rate_tracking import RateTrackingGains, RateTrackingPolicy, load_tuned_gains, rate_tracking_tension_hat
from tether_env import dynamics
from tether_env.envs.core import make_params, mission_defaults, params_for_mission, state_and_mission_from_obs


def _states(rng, n):
    return np.stack([rng.uniform(0.05, 2.0, n), rng.normal(0, 0.3, n), rng.uniform(-1, 1, n),
                     rng.normal(0, 0.3, n), rng.uniform(-0.5, 0.5, n), rng.normal(0, 0.5, n)])


def test_law_makes_the_rate_error_decay_at_rate_k_d():
    # T_hat = F_free + k_d (Lambda' - Lambda u_ref) gives Lambda'' = k_d (Lambda u_ref - Lambda') by Eq. (1a).
    rng = np.random.default_rng(0)
    s = _states(rng, 50)
    g = RateTrackingGains(c=0.4, taper=2.5, k_theta=0.3, k_dtheta=0.2, g_phi=0.5, k_d=7.0, phi_fade=0.5)
    lam_m = 0.7
    t_hat = rate_tracking_tension_hat(s, lam_m, g)
    lam, dlam, th, dth, ph, dph = s
    ddlam, _, _ = dynamics.accelerations(lam, dlam, dth, dph, np.sin(th), np.cos(th), np.sin(ph), np.cos(ph), t_hat)
    f = np.clip(np.log(lam / lam_m) / math.log(g.taper), -1, 1)
    a, b = dph**2, 4 * ph**2
    u = -g.c * f + g.k_theta * np.sin(th) + g.k_dtheta * dth + g.g_phi * (1 - g.phi_fade * (1 - abs(f))) * (a - b) / (a + b + g.eps)
    u = np.clip(u, -g.u_max, g.u_max)
    np.testing.assert_allclose(ddlam, g.k_d * (lam * u - dlam), rtol=1e-12, atol=1e-12)


def test_phase_gated_absolute_rate_term_adds_kp_gate_times_the_length_error():
    # Lambda'' = k_d (Lambda u_ref + kp gate (Lambda_m - Lambda) - Lambda'), gate = clip((sin Theta + gate_dth Theta' - s0) / w, 0, 1).
    rng = np.random.default_rng(1)
    s = _states(rng, 200)
    base = RateTrackingGains(c=0.4, taper=2.5, k_theta=0.3, k_dtheta=0.2, g_phi=0.5, k_d=7.0, phi_fade=0.5)
    g = RateTrackingGains(**{**base.__dict__, "kp": 1.3, "gate_s0": -0.2, "gate_w": 0.1, "gate_dth": 0.4})
    lam_m = 0.7
    lam, dlam, th, dth, ph, dph = s
    acc = lambda t: dynamics.accelerations(lam, dlam, dth, dph, np.sin(th), np.cos(th), np.sin(ph), np.cos(ph), t)[0]
    gate = np.clip((np.sin(th) + 0.4 * dth + 0.2) / 0.1, 0.0, 1.0)
    assert 0 < (gate == 0).sum() and 0 < (gate == 1).sum() and ((gate > 0) & (gate < 1)).any()
    diff = acc(rate_tracking_tension_hat(s, lam_m, g)) - acc(rate_tracking_tension_hat(s, lam_m, base))
    np.testing.assert_allclose(diff, 7.0 * 1.3 * gate * (lam_m - lam), rtol=1e-10, atol=1e-12)
    # The defaults leave the gate open and the term off: the law is the plain rate-tracking law.
    d = RateTrackingGains()
    assert d.kp == 0.0 and np.all((np.sin(th) - d.gate_s0) / d.gate_w >= 1.0)
    open_gate = RateTrackingGains(**{**base.__dict__, "kp": 1.3})
    np.testing.assert_allclose(acc(rate_tracking_tension_hat(s, lam_m, open_gate)) - acc(rate_tracking_tension_hat(s, lam_m, base)),
                               7.0 * 1.3 * (lam_m - lam), rtol=1e-10, atol=1e-12)


def test_law_rests_at_the_mission_state():
    # At the mission state the law asks for the radial-equilibrium tension 3 Lambda_m.
    g = load_tuned_gains("deploy")
    s = np.array([[0.7], [0.0], [0.0], [0.0], [0.0], [0.0]])
    assert rate_tracking_tension_hat(s, 0.7, g)[0] == pytest.approx(3 * 0.7, rel=1e-12)


def test_policy_reads_each_rows_mission():
    fam = make_params("retrieve", l0_range_km=(20.0, 150.0), lm_range_km=(0.5, 5.0))
    env = gym.make_vec("TetherRetrieve-v0", num_envs=4, l0_range_km=(20.0, 150.0), lm_range_km=(0.5, 5.0))
    obs, _ = env.reset(seed=3)
    pol = RateTrackingPolicy(env)
    a, _ = pol.predict(obs)
    assert a.shape == (4, 1) and a.dtype == np.float32 and np.isfinite(a).all()
    for i in range(4):  # each row alone gives the same action
        ai, _ = pol.predict(obs[i])
        assert ai[0] == pytest.approx(a[i, 0], abs=1e-6)
    state, mp = state_and_mission_from_obs(obs, fam)
    assert len(set(np.round(mp.lam_m, 6))) == 4


def test_policy_handles_a_collapse_observation():
    env = gym.make("TetherRetrieve-v0")
    obs, _ = env.reset(seed=0)
    obs = obs.copy()
    obs[0] = 0.0
    a, _ = RateTrackingPolicy(env).predict(obs)
    assert np.isfinite(a).all()


@pytest.mark.parametrize("bad", [dict(c=-1.0), dict(taper=1.0), dict(eps=0.0), dict(u_max=0.0), dict(phi_fade=1.5),
                                 dict(k_d=float("nan")), dict(c="0.3"), dict(g_phi=True),
                                 dict(kp=-0.1), dict(gate_w=0.0), dict(gate_s0=float("inf"))])
def test_bad_gains_are_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        RateTrackingGains(**bad)


def test_tuned_gains_ship_for_both_scenarios():
    with pytest.raises(ValueError, match="scenario"):
        load_tuned_gains("orbit")
    for sc in ("deploy", "retrieve"):
        assert isinstance(load_tuned_gains(sc), RateTrackingGains)


def test_stopping_tension_lets_the_initial_payout_stop_before_the_mission_length():
    # The ceiling is at least m v0^2 / |lm - l0|: constant full tension stops v0 within |lm - l0| / 2.
    fam = make_params("deploy", l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))
    for l0, lm in [(5.0, 20.0), (0.5, 20.0), (5.0, 150.0), (2.0, 40.0)]:
        mp = params_for_mission(fam, l0, lm)
        _, ldot, _, thdot, phi, phidot = mp.init_physical
        w = math.radians(1.0) / 60.0 * l0 * 1000.0  # deg/min -> m/s at l0
        v0 = math.hypot(ldot * 1000.0 / 60.0, thdot * w * math.cos(math.radians(phi)), phidot * w)
        stop_m = mp.mass_kg * v0**2 / (2.0 * mp.tension_max_N)
        assert stop_m <= 0.5 * abs(lm - l0) * 1000.0 * (1 + 1e-12)
    # The paper's cases keep the 5 x 3 m Omega^2 l ceiling.
    for sc in ("deploy", "retrieve"):
        p = make_params(sc)
        assert p.tension_max_N == pytest.approx(5 * 3 * p.mass_kg * p.omega_rad_s**2 * 100.0 * 1000.0, rel=1e-12)
    rule = mission_defaults(5.0, 20.0, 100.0, make_params("deploy").omega_rad_s, (15.6, 0.0, 0.0, 286.0))
    assert rule["tension_max_N"] == pytest.approx(1604.2, rel=1e-4)


def test_tuner_cli_runs_and_refuses_bad_input(capsys, tmp_path):
    pytest.importorskip("optuna")
    pytest.importorskip("cmaes")
    from agents import tune_classical

    for bad in (["--x0", "bad"], ["--x0", '{"nope": 1}'], ["--x0", '{"kp": 9.0}'], ["--missions", "0"], ["--trials", "0"],
                ["--paper-starts", "-1"], ["--exact", "-2"], ["--sigma0", "0"], ["--deadline-min", "5"],
                ["--deadline-min", "nan"], ["--popsize", "1"]):
        with pytest.raises(SystemExit) as e:
            tune_classical.main(["--out", str(tmp_path / "study1"), "--scenario", "deploy", *bad])
        assert e.value.code == 2
    assert tune_classical.main(["--out", str(tmp_path / "study2"), "--scenario", "deploy", "--trials", "1", "--missions", "1", "--starts", "1"]) == 0
    assert '"scenario": "deploy"' in capsys.readouterr().out
    assert tune_classical.main(["--out", str(tmp_path / "study3"), "--scenario", "retrieve", "--trials", "1", "--missions", "1", "--starts", "1",
                                "--paper-starts", "1", "--exact", "1"]) == 0
    assert '"scenario": "retrieve"' in capsys.readouterr().out
    # --missions 0 --exact 1: the exact paper start alone (the fastest the law family reaches there).
    assert tune_classical.main(["--out", str(tmp_path / "study4"), "--scenario", "deploy", "--trials", "1", "--missions", "0", "--exact", "1"]) == 0
    best = float(capsys.readouterr().out.split('"score": ')[1].split(",")[0])
    g = tune_classical.DEFAULT_X0["deploy"]
    want, _ = tune_classical.objective_value(g, "deploy", [], training_set("deploy", 1, 1000)[1], 1, 1000, 0, 1)
    exact = run_law(g, "deploy", [(1.0, 100.0)], 1, 1000, {k: 0.0 for k in PAPER_RANDOMIZE["deploy"]})
    assert best == want == score(exact, 200.0)


def test_tuning_objective_counts_the_paper_starts_and_the_exact_start():
    from agents import tune_classical

    g = tune_classical.DEFAULT_X0["retrieve"]
    ms, rand = training_set("retrieve", 1, 1000)
    exact = run_law(g, "retrieve", [(100.0, 1.0)], 1, 1000, {k: 0.0 for k in rand})
    base = run_law(g, "retrieve", ms, 1, 1000, rand)
    val, succ = tune_classical.objective_value(g, "retrieve", ms, rand, 1, 1000, paper_starts=0, exact=2)
    assert val == pytest.approx(score(base + 2 * exact, 300.0), rel=1e-12)
    assert succ == pytest.approx(np.mean([r[0] for r in base + 2 * exact]))
    for sc in ("deploy", "retrieve"):  # the starting gains lie inside their search boxes
        x0 = tune_classical.DEFAULT_X0[sc].__dict__
        assert all(lo <= x0[k] <= hi for k, (lo, hi, _) in tune_classical.SEARCH_SPACES[sc].items())


def test_deadline_cuts_episodes_and_shapes_by_the_closest_hold_window():
    # The shipped base gains succeed on the exact paper deployment at 62.7 min: a later deadline changes
    # nothing, an earlier one makes it a time-out at the deadline whose hold-window distance is
    # above 0 and at least the closest single step.
    from agents import tune_classical as tc
    from agents.rate_tracking import load_tuned_gains

    g = load_tuned_gains("deploy")
    exact = {k: 0.0 for k in PAPER_RANDOMIZE["deploy"]}
    [full] = run_law(g, "deploy", [(1.0, 100.0)], 1, 0, exact)
    assert full[0] and 60.0 < full[1] < 65.0
    [late] = run_law(g, "deploy", [(1.0, 100.0)], 1, 0, exact, deadline_min=80.0)
    assert late[:3] == full[:3] and late[3] == 0.0
    [cut] = run_policy(lambda fam: RateTrackingPolicy(fam, g), "deploy", [(1.0, 100.0)], 1, 0, exact, deadline_min=50.0)
    [cut_step] = run_policy(lambda fam: RateTrackingPolicy(fam, g), "deploy", [(1.0, 100.0)], 1, 0, exact)
    assert not cut[0] and cut[1] == pytest.approx(50.0) and cut[3] > 0.0 and cut[3] >= cut_step[3]
    val, succ = tc.objective_value(g, "deploy", [], exact, 1, 0, exact=1, deadline_min=50.0)
    assert succ == 0.0 and val == score([cut], 50.0) and 50.0 + 0.5 * FAIL_EXTRA_MIN <= val
    assert tc.objective_value(g, "deploy", [], exact, 1, 0, exact=1, deadline_min=80.0)[0] == pytest.approx(full[1])
    for bad in (5.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="deadline_min"):
            run_law(g, "deploy", [(1.0, 100.0)], 1, 0, exact, deadline_min=bad)


def test_gain_schedule_picks_each_rows_entry_by_start_length():
    # Rows with l0 >= 2 km use the second gain set, the others the first, in one batch.
    from agents.rate_tracking import check_schedule

    fam = make_params("deploy", l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))
    env = gym.make_vec("TetherDeploy-v0", num_envs=6, l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))
    obs, _ = env.reset(seed=5)
    _, mp = state_and_mission_from_obs(obs, fam)
    assert (mp.l0_km >= 2.0).any() and (mp.l0_km < 2.0).any()
    g1, g2 = RateTrackingGains(c=0.3, k_d=0.3), RateTrackingGains(c=1.2, k_d=0.5)
    a1 = RateTrackingPolicy(env, g1).tension_hat(obs)  # unclipped: the start saturates the actions
    a2 = RateTrackingPolicy(env, g2).tension_hat(obs)
    a = RateTrackingPolicy(env, [(0.0, g1), (2.0, g2)]).tension_hat(obs)
    np.testing.assert_array_equal(a, np.where(mp.l0_km >= 2.0, a2, a1))
    assert not np.array_equal(a1, a2)
    for bad in ([(0.5, g1)], [(0.0, g1), (0.0, g2)], [(0.0, g1), (2.0, "gains")], []):
        with pytest.raises(ValueError, match="schedule"):
            check_schedule(bad)


def test_tuner_writes_a_schedule_entry(tmp_path, monkeypatch, capsys):
    pytest.importorskip("optuna")
    pytest.importorskip("cmaes")
    import json as _json

    from agents import rate_tracking, tune_classical

    f = tmp_path / "gains.json"
    f.write_text(_json.dumps({"deploy": {"gains": {"c": 0.4}, "score_min": 1.0}}))
    monkeypatch.setattr(tune_classical, "GAINS_FILE", f)
    monkeypatch.setattr(rate_tracking, "GAINS_FILE", f)
    with pytest.raises(SystemExit):  # the paper's case (l0 = 1 km) is not in the entry's range
        tune_classical.main(["--out", str(tmp_path / "study5"), "--scenario", "deploy", "--l0-min-km", "2", "--exact", "1", "--trials", "1"])
    with pytest.raises(SystemExit):
        tune_classical.main(["--out", str(tmp_path / "study6"), "--scenario", "deploy", "--l0-min-km", "7", "--trials", "1"])
    assert all(m[0] >= 2.0 for m in draw_missions("deploy", 6, 1000, 2.0))
    assert tune_classical.main(["--out", str(tmp_path / "study7"), "--scenario", "deploy", "--l0-min-km", "2", "--trials", "1", "--missions", "1",
                                "--starts", "1", "--write"]) == 0
    data = _json.loads(f.read_text())["deploy"]
    assert data["gains"] == {"c": 0.4} and [e["l0_min_km"] for e in data["schedule"]] == [2.0]
    sched = rate_tracking.load_tuned_schedule("deploy")
    assert [e[0] for e in sched] == [0.0, 2.0] and sched[0][1].c == 0.4


def test_tuner_write_keeps_a_hand_written_note(tmp_path, monkeypatch, capsys):
    pytest.importorskip("optuna")
    pytest.importorskip("cmaes")
    import json as _json

    from agents import tune_classical

    f = tmp_path / "gains.json"
    f.write_text(_json.dumps({"deploy": {"gains": {"c": 0.4}, "note": "by hand"}}))
    monkeypatch.setattr(tune_classical, "GAINS_FILE", f)
    args = ["--scenario", "deploy", "--trials", "1", "--missions", "1", "--starts", "1", "--write", "--out", str(tmp_path / "s")]
    assert tune_classical.main(args) == 0
    entry = _json.loads(f.read_text())["deploy"]
    assert entry["previous_note"] == "by hand" and "note" not in entry
    assert tune_classical.main([*args[:-1], str(tmp_path / "s2"), "--note", "new study"]) == 0
    assert _json.loads(f.read_text())["deploy"]["note"] == "new study"
    assert draw_missions("deploy", 0, 1000) == []


def test_hold_curve_floors_the_payout_only_short_of_the_hold_length():
    # Short of hold_frac Lambda_m the commanded rate is max(ref, sqrt(2 a_hold T_max gap)); beyond it
    # the law may reel in (an overshoot of the hold length is pulled back, the bug this guards).
    rng = np.random.default_rng(2)
    s = _states(rng, 300)
    lam, dlam, th, dth, ph, dph = s
    lam_m, t_max = 1.2, 15.0
    base = RateTrackingGains(c=0.4, taper=2.5, k_theta=0.3, k_dtheta=0.2, g_phi=0.5, k_d=7.0, kp=1.1, gate_s0=-0.2, gate_w=0.1)
    held = RateTrackingGains(**{**base.__dict__, "hold_frac": 0.5, "a_hold": 0.3})
    acc = lambda t: dynamics.accelerations(lam, dlam, dth, dph, np.sin(th), np.cos(th), np.sin(ph), np.cos(ph), t)[0]
    ref_base = dlam + acc(rate_tracking_tension_hat(s, lam_m, base, t_max)) / 7.0   # Lambda'' = k_d (ref - Lambda')
    ref_held = dlam + acc(rate_tracking_tension_hat(s, lam_m, held, t_max)) / 7.0
    gap = 0.5 * lam_m - lam
    want = np.where(gap > 0, np.maximum(ref_base, np.sqrt(2 * 0.3 * t_max * np.maximum(gap, 0))), ref_base)
    np.testing.assert_allclose(ref_held, want, rtol=1e-9, atol=1e-9)
    assert (gap <= 0).any() and (ref_held[gap <= 0] < 0).any()  # reeling in is still allowed past the hold length


def test_phi_amplitude_slows_the_log_rate_as_stated():
    # c_A = c / (1 + (phi^2 + phi'^2/4) / phi_a0^2): with only the c term, Lambda'' = k_d (-Lambda c_A f - Lambda').
    rng = np.random.default_rng(3)
    s = _states(rng, 100)
    lam, dlam, th, dth, ph, dph = s
    g = RateTrackingGains(c=0.6, taper=3.0, g_phi=0.0, k_d=4.0, u_max=50.0, phi_a0=0.1)
    ddlam = dynamics.accelerations(lam, dlam, dth, dph, np.sin(th), np.cos(th), np.sin(ph), np.cos(ph),
                                   rate_tracking_tension_hat(s, 0.8, g))[0]
    f = np.clip(np.log(lam / 0.8) / math.log(3.0), -1, 1)
    c_a = 0.6 / (1 + (ph**2 + dph**2 / 4) / 0.01)
    np.testing.assert_allclose(ddlam, 4.0 * (-lam * c_a * f - dlam), rtol=1e-10, atol=1e-12)


def test_phi_modulation_shuts_off_below_phi_off():
    # depth x clip(5 (A / phi_off - 1), 0, 1), A = sqrt(phi^2 + phi'^2/4): off below phi_off, whole from 1.2 phi_off.
    rng = np.random.default_rng(4)
    s = _states(rng, 400)
    lam, dlam, th, dth, ph, dph = s
    base = RateTrackingGains(c=0.4, taper=2.5, k_theta=0.3, k_dtheta=0.2, g_phi=0.5, k_d=7.0, u_max=50.0)
    gated = RateTrackingGains(**{**base.__dict__, "phi_off": 0.3})
    acc = lambda t: dynamics.accelerations(lam, dlam, dth, dph, np.sin(th), np.cos(th), np.sin(ph), np.cos(ph), t)[0]
    amp = np.sqrt(ph**2 + dph**2 / 4)
    w = np.clip(5 * (amp / 0.3 - 1), 0, 1)
    assert (w == 0).any() and (w == 1).any() and ((w > 0) & (w < 1)).any()
    a, b = dph**2, 4 * ph**2
    mod = 0.5 * (a - b) / (a + b + base.eps)
    diff = acc(rate_tracking_tension_hat(s, 0.8, gated)) - acc(rate_tracking_tension_hat(s, 0.8, base))
    np.testing.assert_allclose(diff, 7.0 * lam * mod * (w - 1), rtol=1e-9, atol=1e-10)


def test_coasting_only_brakes_a_payout():
    # brake_frac: zero tension while 0 < Lambda' < sqrt(2 brake_frac T_max (Lambda_m - Lambda)) and the
    # tether is faster than the law asks; never while it falls in (a coast there would reel in harder).
    rng = np.random.default_rng(5)
    s = _states(rng, 600)
    lam, dlam, th, dth, ph, dph = s
    lam_m, t_max = 1.2, 15.0
    base = RateTrackingGains(c=0.4, taper=2.5, k_theta=0.3, k_dtheta=0.2, g_phi=0.5, k_d=7.0)
    coast = RateTrackingGains(**{**base.__dict__, "brake_frac": 0.4})
    t_base = rate_tracking_tension_hat(s, lam_m, base, t_max)
    t_coast = rate_tracking_tension_hat(s, lam_m, coast, t_max)
    ref = dlam - (t_base - dynamics.radial_accel_free(lam, dph, dth, np.cos(th), np.sin(ph), np.cos(ph))) / 7.0
    v_brake = np.sqrt(2 * 0.4 * t_max * np.maximum(lam_m - lam, 0))
    want = (dlam > 0) & (dlam > ref) & (dlam < v_brake)
    assert want.any() and (~want).any() and ((dlam < 0) & (dlam > ref) & (dlam < v_brake)).any()
    np.testing.assert_array_equal(t_coast == 0.0, want)
    np.testing.assert_allclose(t_coast[~want], t_base[~want], rtol=0, atol=0)


def test_gain_region_overrides_the_schedule_exactly_inside_its_box():
    from agents.rate_tracking import check_region

    fam = make_params("deploy", l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))
    env = gym.make_vec("TetherDeploy-v0", num_envs=12, l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))
    obs, _ = env.reset(seed=5)
    _, mp = state_and_mission_from_obs(obs, fam)
    g1, g2, g3 = RateTrackingGains(c=0.3, k_d=0.3), RateTrackingGains(c=1.2, k_d=0.5), RateTrackingGains(c=2.0, k_d=0.9)
    box = ((0.5, 2.0), (20.0, 60.0))
    inside = (mp.l0_km >= 0.5) & (mp.l0_km <= 2.0) & (mp.lm_km >= 20.0) & (mp.lm_km <= 60.0)
    assert inside.any() and (~inside).any()
    sched = [(0.0, g1), (2.0, g2)]
    a = RateTrackingPolicy(env, sched, regions=[(*box, g3)]).tension_hat(obs)
    base = RateTrackingPolicy(env, sched).tension_hat(obs)  # explicit gains: no shipped regions
    np.testing.assert_array_equal(a, np.where(inside, RateTrackingPolicy(env, g3).tension_hat(obs), base))
    for l0, lm in (((2.0, 0.5), (20.0, 60.0)), ((0.5,), (20.0, 60.0)), ((0.5, float("nan")), (20.0, 60.0)), ((0.0, 2.0), (1, 2))):
        with pytest.raises(ValueError, match="gain region"):
            check_region(l0, lm)
    with pytest.raises(ValueError, match="RateTrackingGains"):
        RateTrackingPolicy(env, sched, regions=[(*box, "gains")])


def test_tuner_writes_a_gain_region(tmp_path, monkeypatch, capsys):
    pytest.importorskip("optuna")
    pytest.importorskip("cmaes")
    import json as _json

    from agents import rate_tracking, tune_classical

    f = tmp_path / "gains.json"
    f.write_text(_json.dumps({"deploy": {"gains": {"c": 0.4}, "score_min": 1.0, "schedule": []}}))
    monkeypatch.setattr(tune_classical, "GAINS_FILE", f)
    monkeypatch.setattr(rate_tracking, "GAINS_FILE", f)
    box = ((0.5, 2.0), (20.0, 35.0))
    ms = draw_missions("deploy", 8, 1000, region=box)
    assert all(0.5 <= a <= 2.0 and 20.0 <= b <= 35.0 for a, b in ms)
    for bad in (["--region", "0.5:2,20:35", "--exact", "1"],  # the paper's case (lm = 100) is outside
                ["--region", "0.4:2,20:35"], ["--region", "2:0.5,20:35"], ["--region", "0.5:2"],
                ["--region", "0.5:2,20:35", "--l0-min-km", "2"]):
        with pytest.raises(SystemExit):
            tune_classical.main(["--out", str(tmp_path / "study8"), "--scenario", "deploy", "--trials", "1", *bad])
    argv = ["--scenario", "deploy", "--region", "0.5:2,20:35", "--trials", "1", "--missions", "1", "--starts", "1", "--write"]
    assert tune_classical.main(argv) == 0
    assert tune_classical.main(argv + ["--note", "again"]) == 0  # the same box is replaced, not added
    data = _json.loads(f.read_text())["deploy"]
    assert data["gains"] == {"c": 0.4} and len(data["regions"]) == 1 and data["regions"][0]["note"] == "again"
    regions = rate_tracking.load_tuned_regions("deploy")
    assert [(r[0], r[1]) for r in regions] == [box]
    fam = make_params("deploy", l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))
    assert RateTrackingPolicy(fam).regions[0][:2] == box  # the shipped law picks it up
    # Retuning the base gains keeps the regions.
    assert tune_classical.main(["--out", str(tmp_path / "study9"), "--scenario", "deploy", "--trials", "1", "--missions", "1", "--starts", "1", "--write"]) == 0
    assert len(_json.loads(f.read_text())["deploy"]["regions"]) == 1
