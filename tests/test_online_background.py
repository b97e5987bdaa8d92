"""info-mpc with ``[mpc] background_lag``: the refresh and the relinearisation on a background thread.

References: :class:`infoctl.OnlineBelief` replayed on the episode's samples with the schedule the
controller documents (a copy relinearised at step s, given every later sample, in use from sample
s + lag); the beliefs the planning refreshes were started with; a second run of the same seed;
with lag 1, the episode of the control thread alone (``background_lag = 0``), bitwise.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_online_control import cache, monkeypatch_module, scenario_file  # noqa: F401

from infoctl import online
from infoctl.config import ConfigError
from infoctl.inference.online_belief import OnlineBelief
from infoctl.recognition import run_episode
from infoctl.scenarios import base

LAG, EVERY = 2, 4
MPC = (
    f"\n[mpc]\nhorizon = 10\nmax_time_s = 0.4\nrelinearize_every = {EVERY}\n"
    f"belief_refresh = {EVERY}\nbackground_lag = {LAG}\n"
)


@pytest.fixture(scope="module")
def background_scenario(tmp_path_factory, cache):  # noqa: F811
    d = tmp_path_factory.mktemp("bg")
    # eps tiny: no early stop, so every relinearisation and refresh of the 10 steps happens
    return base.load(scenario_file(d, "bg.toml", MPC, **{"eps = 1e-4": "eps = 1e-12"}))


def replay(sc, run):
    """The online beliefs after every sample, and the beliefs the refreshes start from, by the
    documented schedule (relinearisations at steps EVERY/2 + m EVERY, in use from the sample
    LAG steps later; refreshes at steps m EVERY)."""
    pr, mp = sc.prior(), sc.config["mpc"]
    b = OnlineBelief(sc.gp, pr.mean, pr.cov, sc.config["belief"]["form"], max_samples=mp["window"])
    b.observe(run.xs[0], run.ys[0])
    means, covs, refreshed = [b.mean], [b.cov], {}
    shadow = None
    for k in range(run.us.shape[0]):
        if k and k % EVERY == EVERY // 2:
            c = b.copy()
            c.relinearize()
            shadow = (c, k + LAG)
        if k and k % EVERY == 0:
            refreshed[k] = b.belief
        b.observe(run.xs[k + 1], run.ys[k + 1])
        if shadow is not None:
            shadow[0].observe(run.xs[k + 1], run.ys[k + 1])
            if k + 1 == shadow[1]:  # in use from this sample on
                b, shadow = shadow[0], None
        means.append(b.mean)
        covs.append(b.cov)
    return np.array(means), np.array(covs), refreshed


def test_background_schedule_gives_the_documented_beliefs(background_scenario, monkeypatch):
    sc = background_scenario
    calls, used, real = [], [], online._planning_ocp

    def planning_ocp(prob, sh, b, r, t, *a):
        ocp = real(prob, sh, b, r, t, *a)
        calls.append((round(t / sc.dt), b, ocp.p_value))
        return ocp

    solve = online.ILQRSolver.solve

    def recording_solve(self, ocp, u0, **kw):
        used.append(ocp.p_value)
        return solve(self, ocp, u0, **kw)

    monkeypatch.setattr(online, "_planning_ocp", planning_ocp)
    monkeypatch.setattr(online.ILQRSolver, "solve", recording_solve)
    ep = run_episode(sc, "D=3", "info-mpc", seed=0)
    run = ep.online
    n = run.us.shape[0]
    assert n == 10 and run.settings.background_lag == LAG
    assert run.background_cpu_s > 0
    means, covs, refreshed = replay(sc, run)
    # the same computations in the same order on the other thread: equal to round-off (bitwise
    # on one machine; 1e-12 leaves room for a BLAS that splits work by thread)
    np.testing.assert_allclose(run.means, means, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(run.covs, covs, rtol=1e-12, atol=1e-16)
    # refreshes started at k = 4, 8 with the belief of that step (after the relinearisation put
    # to use at k), the first plan's OCP before them
    assert [k for k, _, _ in calls] == [0, 4, 8]
    for k, b, _ in calls[1:]:
        np.testing.assert_allclose(b.mean, refreshed[k].mean, rtol=1e-12)
        np.testing.assert_allclose(b.cov, refreshed[k].cov, rtol=1e-12)
    # and each is planned with from k + LAG on: replans 1 .. 5 with the prior's, 6 .. 9 with the
    # refresh of step 4 (the refresh of step 8 would be used from step 10)
    assert len(used) == n - 1  # the first plan is applied at step 0
    for k, p in enumerate(used, start=1):
        want = calls[0][2] if k < 4 + LAG else calls[1][2]
        assert p is want, k


def test_background_episode_is_reproducible(background_scenario):
    a = run_episode(background_scenario, "D=5", "info-mpc", seed=3).online
    b = run_episode(background_scenario, "D=5", "info-mpc", seed=3).online
    for name in ("xs", "us", "ys", "means", "covs"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.final_mean, b.final_mean)
    np.testing.assert_array_equal(a.final_cov, b.final_cov)


def test_copy_of_an_online_belief_is_independent(background_scenario):
    sc = background_scenario
    pr = sc.prior()
    rng = np.random.default_rng(0)
    xs = sc.gp.X[rng.choice(sc.gp.X.shape[0], 6, replace=False)]
    ys = rng.standard_normal((6, sc.gp.dy))
    a = OnlineBelief(sc.gp, pr.mean, pr.cov)
    for x, y in zip(xs[:3], ys[:3], strict=True):
        a.observe(x, y)
    mean, cov = a.mean, a.cov
    c = a.copy()
    c.relinearize()
    for x, y in zip(xs[3:], ys[3:], strict=True):
        c.observe(x, y)
    np.testing.assert_array_equal(a.mean, mean)  # the original is untouched
    np.testing.assert_array_equal(a.cov, cov)
    for x, y in zip(xs[3:], ys[3:], strict=True):
        a.observe(x, y)
    d = OnlineBelief(sc.gp, pr.mean, pr.cov)
    for x, y in zip(xs[:3], ys[:3], strict=True):
        d.observe(x, y)
    d.relinearize()
    for x, y in zip(xs[3:], ys[3:], strict=True):
        d.observe(x, y)
    np.testing.assert_array_equal(c.mean, d.mean)  # the copy behaves as the original would
    np.testing.assert_array_equal(c.cov, d.cov)


def test_background_lag_longer_than_a_period_is_refused(tmp_path, cache):  # noqa: F811
    sc = base.load(scenario_file(tmp_path, "lag.toml", "\n[mpc]\nbackground_lag = 11\n"))
    with pytest.raises(ConfigError, match="mpc.background_lag: must be <= mpc.belief_refresh = 10"):
        run_episode(sc, "D=1", "info-mpc")


def test_background_episode_stops_at_the_first_certain_belief(tmp_path, cache):  # noqa: F811
    # the update of a sample runs beside the next replan; the stop is decided before that
    # step's input is applied, so the episode ends at the same sample as on one thread
    sc = base.load(scenario_file(tmp_path, "stop.toml", MPC, **{"eps = 1e-4": "eps = 0.05"}))
    run = run_episode(sc, "D=3", "info-mpc", seed=1).online
    n = run.us.shape[0]
    means, covs, _ = replay(sc, run)
    f2 = np.sum(covs**2, axis=(1, 2))
    eps = sc.config["belief"]["eps"]
    assert np.all(f2[:n] >= eps)
    assert f2[n] < eps and n < 10, (f2, n)  # stopped by the belief, before max_time_s
    assert "eps" in run.stop_reason
    assert len(run.replans) == n - 1  # the replan beside the last update is not recorded
    np.testing.assert_allclose(run.means, means, rtol=1e-12, atol=1e-14)


def test_background_lag_1_is_the_control_threads_episode(tmp_path, cache):  # noqa: F811
    # on the arm (dy = 2) lag 1 is the schedule of the control thread: the relinearisation of
    # step s is in use from sample s + 1, the refresh of step k from step k + dy - 1 = k + 1
    runs = []
    for lag in (0, 1):
        mpc = MPC.replace(f"background_lag = {LAG}", f"background_lag = {lag}")
        sc = base.load(scenario_file(tmp_path, f"lag{lag}.toml", mpc, **{"eps = 1e-4": "eps = 1e-12"}))
        assert sc.gp.dy == 2
        runs.append(run_episode(sc, "D=1", "info-mpc", seed=2).online)
    a, b = runs
    assert b.background_cpu_s > 0 and a.background_cpu_s == 0
    for name in ("xs", "us", "ys", "means", "covs", "final_mean", "final_cov"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert [r["cost"] for r in a.replans] == [r["cost"] for r in b.replans]
