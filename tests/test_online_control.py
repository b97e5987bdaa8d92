"""Online control (infoctl.online, controller info-mpc) and the joint batch history on a reduced arm.

References: the plants' ``execute`` for their stepwise interface; ``infoctl.update`` on every
executed sample for the belief the controller built online; ``trajectory_moments`` plus a Kalman
update for the ``history = "all"`` belief; the previous plan's policy for a failed replan.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from support import subprocess_env

import infoctl
from infoctl import online
from infoctl.config import ConfigError
from infoctl.inference.online_belief import FIXED_POINT_TOL
from infoctl.recognition import episode_json, run_episode
from infoctl.scenarios import base

ROOT = Path(__file__).resolve().parents[1]
ARM = ROOT / "models" / "arm.toml"
SMALL = {
    # the paper's uniform grid, reduced (the shipped qdot spacing has its own tests:
    # tests/scenarios/arm/test_training_design.py)
    "grid = [9, 25]": "grid = [7, 7]",
    "qdot_power = 2.0": "qdot_power = 1.0",
    "horizon = 100": "horizon = 20",
    "dt = 0.01": "dt = 0.04",
    "n_max = 10": "n_max = 2",
    "restarts = 2": "restarts = 1",
    "max_iter = 100": "max_iter = 30",
}


def small_text(extra: str = "", **replace: str) -> str:
    # the shipped [mpc] section out: the tests give their own
    text, n = re.subn(r"\n\[mpc\]\n(?:#.*\n|\w+ = .*\n)*", "\n", ARM.read_text())
    assert n == 1
    for a, b in {**SMALL, **replace}.items():
        assert a in text, a
        text = text.replace(a, b)
    return text + extra


@pytest.fixture(scope="module")
def cache(tmp_path_factory, monkeypatch_module):
    d = tmp_path_factory.mktemp("cache")
    monkeypatch_module.setenv("INFOCTL_CACHE", str(d))
    return d


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def scenario_file(tmp_path: Path, name: str, extra: str = "", **replace: str) -> Path:
    p = tmp_path / name
    p.write_text(small_text(extra, **replace))
    return p


@pytest.fixture(scope="module")
def mpc_scenario(tmp_path_factory, cache):
    # no relinearisation and a window longer than the episode: the belief is then the batch
    # update on every sample (checked below)
    d = tmp_path_factory.mktemp("scen")
    p = scenario_file(
        d, "arm_mpc.toml", "\n[mpc]\nhorizon = 10\nmax_time_s = 0.4\nrelinearize_every = 1000\n"
    )
    return base.load(p)


def test_stepwise_plant_gives_the_samples_of_execute(mpc_scenario):
    sc = mpc_scenario
    x0 = sc.config["planning"]["x0"]
    policy = lambda t, x: np.array([4.0 - 2.0 * x[1]])  # noqa: E731
    xs, us, ys = sc.plant("D=3").execute(policy, x0, 8, np.random.default_rng(3))
    plant, rng = sc.plant("D=3"), np.random.default_rng(3)
    x, y = plant.start(x0, rng)
    got_x, got_u, got_y = [x], [], [y]
    for t in range(8):
        x, u, y = plant.advance(policy(t, x), rng)
        got_x.append(x), got_u.append(u), got_y.append(y)
    np.testing.assert_array_equal(np.array(got_x), xs)
    np.testing.assert_array_equal(np.array(got_u), us)
    np.testing.assert_array_equal(np.array(got_y), ys)


def test_finger_stepwise_plant_gives_the_samples_of_execute():
    from infoctl.scenarios.finger.plant import X0, FingerPlant

    policy = lambda t, x: np.array([0.2, 0.3])  # noqa: E731
    xs, us, ys = FingerPlant("tumbler").execute(policy, X0, 5, np.random.default_rng(1))
    plant, rng = FingerPlant("tumbler"), np.random.default_rng(1)
    x, y = plant.start(X0, rng)
    out = [(x, y)]
    for t in range(5):
        x, _, y = plant.advance(policy(t, x), rng)
        out.append((x, y))
    np.testing.assert_array_equal(np.array([o[0] for o in out]), xs)
    np.testing.assert_array_equal(np.array([o[1] for o in out]), ys)


def slr_update(gp, xs, ys, prior, anchor):
    """The prior conditioned on the samples through the statistical linear regression
    y = A theta + b + e of their joint Gaussian at ``anchor`` (trajectory_moments): the reference
    of a relinearised belief."""
    M, C, S = infoctl.trajectory_moments(gp, xs, anchor.mean, anchor.cov)
    A = np.linalg.solve(anchor.cov, C).T
    Om = S - A @ C
    Kg = np.linalg.solve(A @ prior.cov @ A.T + Om, A @ prior.cov).T
    m = prior.mean + Kg @ (ys.reshape(-1) - M - A @ (prior.mean - anchor.mean))
    return m, prior.cov - Kg @ A @ prior.cov


def assert_fixed_point(gp, xs, ys, prior, belief):
    """``belief`` is the fixed point of the relinearisation: one more SLR step at it gives it back
    (to the stopping tolerance FIXED_POINT_TOL of the iteration, in posterior stds)."""
    m, S = slr_update(gp, xs, ys, prior, belief)
    std = np.sqrt(np.diag(S))
    np.testing.assert_allclose(belief.mean, m, rtol=0, atol=10 * FIXED_POINT_TOL * std.max())
    np.testing.assert_allclose(belief.cov, S, rtol=1e-2)


def test_info_mpc_episode_belief_is_the_batch_update_on_every_sample(mpc_scenario):
    sc = mpc_scenario
    ep = run_episode(sc, "D=3", "info-mpc", seed=0)
    run = ep.online
    n = run.us.shape[0]
    assert 1 <= n <= 10 and run.xs.shape == (n + 1, 2) and run.ys.shape == (n + 1, 2)
    assert ep.interaction_time_s == pytest.approx(n * sc.dt)
    assert ep.energy == pytest.approx(float(np.sum(run.us**2)) * sc.dt)
    prior = sc.prior()
    # the online belief (never relinearised here) after the last sample: the batch update
    m, S = infoctl.update(sc.gp, run.xs, run.ys, prior.mean, prior.cov)
    np.testing.assert_allclose(run.means[-1], m, rtol=0, atol=1e-6 * np.sqrt(S[0, 0]))
    np.testing.assert_allclose(run.covs[-1], S, rtol=1e-6)
    # the final belief: relinearised to its fixed point after motion
    assert run.final_relinearizations >= 2
    assert_fixed_point(sc.gp, run.xs, run.ys, prior, ep.beliefs[-1])
    # the trace: after y_0, then after every step; it starts at the update on y_0 alone
    m0, S0 = infoctl.update(sc.gp, run.xs[:1], run.ys[:1], prior.mean, prior.cov)
    np.testing.assert_allclose(run.means[0], m0, rtol=1e-9)
    assert run.means.shape == (n + 1, 1) and run.t[-1] == pytest.approx(n * sc.dt)
    j = json.loads(json.dumps(episode_json(ep, sc)))
    assert j["interaction_time_s"] == pytest.approx(n * sc.dt)
    assert set(j["step_compute_s"]) >= {"median", "max"} and len(j["belief_trace"]["t"]) == n + 1
    # the first plan is made before motion (converged, not a control step), then one replan
    # per later step
    assert j["replans"]["count"] == n - 1 and j["mpc"]["horizon"] == 10
    assert [rp["step"] for rp in run.replans] == list(range(1, n))
    assert run.first_plan is not None and run.first_plan_s > 0 and j["first_plan_s"] == run.first_plan_s
    assert run.first_plan.iterations > 1 and run.step_compute_s.shape == run.step_cpu_s.shape == (n,)
    assert ep.solver == "ilqr" and ep.r == pytest.approx(float(sc.config["planning"]["r"]))


def test_failed_replan_keeps_the_previous_plan(mpc_scenario, monkeypatch):
    sc = mpc_scenario
    real, real_solve, plans, calls = online.solve_ilqr, online.ILQRSolver.solve, [], {"n": 0}

    def flaky(ocp, u0, solve=real, **kw):
        calls["n"] += 1
        if calls["n"] == 3:
            raise ValueError("injected solver trouble")
        if calls["n"] == 4:
            sol = solve(ocp, u0, **kw)
            sol.u[:] = np.nan  # a plan that is not finite
            return sol
        sol = solve(ocp, u0, **kw)
        plans.append((calls["n"], sol))
        return sol

    def flaky_solve(self, ocp, u0, **kw):  # the replans (a persistent ILQRSolver)
        return flaky(ocp, u0, solve=lambda o, u, **k: real_solve(self, o, u, **k), **kw)

    monkeypatch.setattr(online, "solve_ilqr", flaky)  # the first plan
    monkeypatch.setattr(online.ILQRSolver, "solve", flaky_solve)
    ep = run_episode(sc, "D=3", "info-mpc", seed=0)
    run = ep.online
    assert run.us.shape[0] >= 5, run.stop_reason
    # call 1 is the first plan (before motion), call k + 1 the replan at step k
    st = [rp["status"] for rp in run.replans]
    assert [rp["step"] for rp in run.replans[:3]] == [1, 2, 3]
    assert st[1] == "error" and "(not used)" in st[2] and not run.replans[1]["used"]
    assert ep.records[0].status == "max_iterations"
    # steps 2 and 3 apply plan 2 (made at step 1) one and two steps on, with its gains
    _, p2 = plans[1]
    for k, jj in ((2, 1), (3, 2)):
        u = np.clip(p2.u[jj] + p2.K[jj] @ (run.xs[k] - p2.x[jj]), -10.0, 10.0)
        np.testing.assert_allclose(run.us[k], u, rtol=1e-12)
    assert run.replans[3]["used"]  # the episode goes on and replans again


def test_shift_plan_advances_every_array():
    sol = infoctl.Solution(
        x=np.arange(5.0)[:, None],
        u=np.arange(4.0)[:, None],
        K=np.arange(4.0)[:, None, None],
        cost=0.0,
        cost_history=[],
        iterations=1,
        status="converged",
        solver="ilqr",
        info={"al_multipliers": {"lower": np.arange(4.0)[:, None], "upper": np.zeros((4, 1))}, "mu_al": 1.0},
    )
    s = online.shift_plan(sol, 2)
    np.testing.assert_array_equal(s.u[:, 0], [2, 3, 3, 3])
    np.testing.assert_array_equal(s.x[:, 0], [2, 3, 4, 4, 4])
    np.testing.assert_array_equal(s.info["al_multipliers"]["lower"][:, 0], [2, 3, 3, 3])
    np.testing.assert_array_equal(sol.u[:, 0], [0, 1, 2, 3])  # the original is unchanged


def test_history_all_conditions_the_prior_on_every_touch(tmp_path, cache):
    sc = base.load(
        scenario_file(
            tmp_path, "all.toml", **{'nearest = "euclidean"': 'nearest = "euclidean"\nhistory = "all"'}
        )
    )
    assert sc.config["belief"]["history"] == "all"
    ep = run_episode(sc, "D=1", "info", seed=1, n_max=2)
    assert ep.updates == 2 and ep.interaction_time_s == pytest.approx(2 * sc.horizon * sc.dt)
    prior, b1 = ep.beliefs[0], ep.beliefs[1]
    r0, r1 = ep.records
    # touch 1 from the prior: the batch update
    m1, S1 = infoctl.update(sc.gp, r0.xs, r0.ys, prior.mean, prior.cov)
    np.testing.assert_allclose(b1.mean, m1, rtol=0, atol=1e-6 * np.sqrt(S1[0, 0]))
    # touch 2: both touches' moments at belief 1 (statistical linear regression), prior updated
    xs, ys = np.vstack([r0.xs, r1.xs]), np.vstack([r0.ys, r1.ys])
    m2, S2 = slr_update(sc.gp, xs, ys, prior, b1)
    np.testing.assert_allclose(ep.beliefs[2].mean, m2, rtol=0, atol=1e-6 * np.sqrt(S2[0, 0]))
    np.testing.assert_allclose(ep.beliefs[2].cov, S2, rtol=1e-6)


@pytest.mark.parametrize(
    "section,message",
    [
        ("replan_every = 0", "mpc.replan_every: must be >= 1"),
        ("max_iter = 1.5", "mpc.max_iter: expected an integer"),
        ("max_time_s = -1.0", "mpc.max_time_s: must be > 0"),
        ("horizon = 0", "mpc.horizon: must be >= 1"),
        ("window = true", "mpc.window: expected an integer"),
        ("belief_refresh = 0", "mpc.belief_refresh: must be >= 1"),
        ("relinearize_every = 0", "mpc.relinearize_every: must be >= 1"),
        ("speed = 3", "mpc.speed: unknown key"),
        ("background_lag = -1", "mpc.background_lag: must be >= 0"),
        ("background_lag = 1.5", "mpc.background_lag: expected an integer"),
    ],
)
def test_bad_mpc_options_name_the_key(tmp_path, section, message):
    p = scenario_file(tmp_path, "bad.toml", f"\n[mpc]\n{section}\n")
    with pytest.raises(ConfigError, match=message):
        base.load_scenario_file(p)


def test_bad_history_and_cross_checks_name_the_key(tmp_path, cache):
    p = scenario_file(
        tmp_path, "h.toml", **{'nearest = "euclidean"': 'nearest = "euclidean"\nhistory = "some"'}
    )
    with pytest.raises(ConfigError, match="belief.history: expected one of all, touch"):
        base.load_scenario_file(p)
    sc = base.load(scenario_file(tmp_path, "r.toml", "\n[mpc]\nhorizon = 5\nreplan_every = 6\n"))
    with pytest.raises(ConfigError, match="mpc.replan_every: must be <= the horizon 5"):
        run_episode(sc, "D=1", "info-mpc")


def test_cli_reports_bad_mpc_option_with_exit_2(tmp_path, cache):
    import subprocess
    import sys

    p = scenario_file(tmp_path, "bad.toml", "\n[mpc]\nreplan_every = 0\n")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "infoctl.cli",
            "recognize",
            str(p),
            "--object",
            "D=1",
            "--controller",
            "info-mpc",
        ],
        capture_output=True,
        text=True,
        env=subprocess_env(cache),
    )
    assert out.returncode == 2 and out.stderr.startswith("error: ") and "mpc.replan_every" in out.stderr
    assert "Traceback" not in out.stderr


def test_planning_belief_refresh_is_spread_over_dy_steps(tmp_path, cache, monkeypatch):
    # reference: the online belief after sample k (the trace) and rho at t = k dt; the refresh
    # started at step k is planned with from step k + dy - 1 on
    sc = base.load(
        scenario_file(
            tmp_path,
            "refresh.toml",
            "\n[mpc]\nhorizon = 10\nmax_time_s = 0.4\nrelinearize_every = 1000\nbelief_refresh = 3\n",
            **{"eps = 1e-4": "eps = 1e-12"},
        )
    )
    calls, real = [], online._planning_ocp
    monkeypatch.setattr(
        online,
        "_planning_ocp",
        lambda prob, sh, b, r, t, *a: calls.append((b, t)) or real(prob, sh, b, r, t, *a),
    )
    ep = run_episode(sc, "D=3", "info-mpc", seed=0)
    run, dy = ep.online, sc.gp.dy
    n = run.us.shape[0]
    assert n == 10
    started = [s for s in range(3, n, 3) if s + dy - 1 <= n - 1]  # installed within the episode
    assert [round(t / sc.dt) for _, t in calls] == [0, *started]
    for b, t in calls[1:]:
        k = round(t / sc.dt)
        np.testing.assert_array_equal(b.mean, run.means[k])
        np.testing.assert_array_equal(b.cov, run.covs[k])


def test_decision_stop_ends_info_mpc_after_the_window_where_the_rule_holds(tmp_path, cache):
    # reference: the episode run to max_time_s; the likelihood scores of its windows of T samples
    # recomputed with numpy from the GP's predict; the stopped episode must be its prefix
    mpc = "\n[mpc]\nhorizon = 10\nmax_time_s = 2.4\nrelinearize_every = 1000\nbelief_refresh = 1000\n"
    lik = 'nearest = "euclidean"\ndecide = "likelihood"'
    full_sc = base.load(scenario_file(tmp_path, "full.toml", mpc, **{'nearest = "euclidean"': lik}))
    full = run_episode(full_sc, "D=3", "info-mpc", seed=0)
    W = full_sc.horizon
    run = full.online
    assert run.us.shape[0] == 60 and run.stop_reason.startswith("max_time_s")
    prior = full_sc.prior()
    d = full_sc.thetas - prior.mean
    ell = -0.5 * np.sum(d * np.linalg.solve(prior.cov, d.T).T, 1)
    scores = []
    for w in range(3):
        xs, ys = run.xs[w * W : (w + 1) * W], run.ys[w * W : (w + 1) * W]
        for i, th in enumerate(full_sc.thetas):
            m, v = full_sc.gp.predict(xs, np.tile(th, (W, 1)))
            s2 = v + np.asarray(full_sc.gp.noise_std) ** 2
            ell[i] -= 0.5 * np.sum((ys - m) ** 2 / s2 + np.log(2 * np.pi * s2))
        scores.append(ell.copy())
    margin = [float(np.diff(np.sort(s)[-2:])[0]) for s in scores]
    # the first later window whose margin exceeds every earlier one's: the stop is due there
    first = next((i for i in (1, 2) if margin[i] > max(margin[:i])), 0)
    thr = margin[first] * (1 - 1e-12)
    stop = f'{lik}\nstop = "decision"\nstop_stable = 1\nstop_margin = {thr!r}'
    sc = base.load(scenario_file(tmp_path, "stop.toml", mpc, **{'nearest = "euclidean"': stop}))
    ep = run_episode(sc, "D=3", "info-mpc", seed=0)
    n = W * (first + 1) - 1  # steps: samples 0 .. W (first + 1) - 1
    assert ep.online.us.shape[0] == n, (ep.stop_reason, margin, thr)
    name = sc.names[int(np.argmax(scores[first]))]
    assert ep.stop_reason.startswith(f"decision settled: {name} after 1 windows of {W} samples")
    np.testing.assert_array_equal(ep.online.xs, run.xs[: n + 1])
    np.testing.assert_array_equal(ep.online.ys, run.ys[: n + 1])
    assert ep.recognized == name
    # a margin no window reaches: the whole episode
    never = f'{lik}\nstop = "decision"\nstop_margin = {10 * max(margin) + 1.0!r}'
    sc = base.load(scenario_file(tmp_path, "never.toml", mpc, **{'nearest = "euclidean"': never}))
    assert run_episode(sc, "D=3", "info-mpc", seed=0).online.us.shape[0] == 60
