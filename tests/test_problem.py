"""infoctl.InfoEnergyProblem: its cost against the formula evaluated with the numpy reference MI
(infoctl.inference.reference, determinants by slogdet), its rho schedule and dynamics
parameters, the two solvers on it, and its errors."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import random_belief, random_gp

import infoctl
from infoctl.inference.reference import mutual_information_naive


def _dyn(x, u):
    return ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - 0.5 * x[0]))


def _problem(gp, **kw):
    args = dict(x0=[-0.5, 0.2], horizon=12, u_min=[-2.0], u_max=[2.0], r=0.05, info_weight=3.0, rho=2.0)
    return infoctl.InfoEnergyProblem(gp, _dyn, **(args | kw))


def test_mutual_information_matches_the_numpy_reference():
    gp = random_gp(21)
    mu, Sigma = random_belief(22)
    prob = _problem(gp)
    xs = np.random.default_rng(23).uniform(-1.5, 1.5, (13, 2))
    mi = prob.mutual_information(xs, mu, Sigma)
    assert mi.shape == (13,)
    ref = np.array([mutual_information_naive(gp, x, mu, Sigma) for x in xs])
    np.testing.assert_allclose(mi, ref, rtol=1e-8, atol=1e-10)


def test_cost_is_the_info_energy_formula_with_barriers_and_rho_schedule():
    gp = random_gp(31)
    mu, Sigma = random_belief(32)
    lo, hi = np.array([-np.inf, -1.0]), np.array([1.2, np.inf])
    prob = _problem(gp, rho_decay=0.3, barrier_lo=lo, barrier_hi=hi, barrier_weight=0.7, barrier_slope=4.0)
    n, r = 2, 0.2
    ocp = prob.ocp(mu, Sigma, n=n, r=r)
    us = np.random.default_rng(33).uniform(-2, 2, (12, 1))
    xs = ocp.rollout(us)
    # the rollout is the given dynamics
    x = np.array([-0.5, 0.2])
    for t in range(12):
        x = np.array([x[0] + 0.1 * x[1], x[1] + 0.1 * (us[t, 0] - 0.5 * x[0])])
        np.testing.assert_allclose(xs[t + 1], x, rtol=1e-12, atol=1e-12)
    rho = 2.0 * np.exp(-0.3 * n**2)

    def stage(x, u):
        c = 3.0 * np.exp(-rho * mutual_information_naive(gp, x, mu, Sigma)) + r * float(u @ u)
        return c + 0.7 * np.exp(-4.0 * (hi[0] - x[0])) + 0.7 * np.exp(-4.0 * (x[1] - lo[1]))

    J = sum(stage(xs[t], us[t]) for t in range(12)) + stage(xs[12], np.zeros(1))
    assert ocp.cost(xs, us) == pytest.approx(J, rel=1e-9)
    assert prob.rho(n) == pytest.approx(rho, rel=1e-15)


def test_dynamics_parameters_are_set_per_plan():
    gp = random_gp(41)
    mu, Sigma = random_belief(42)
    prob = infoctl.InfoEnergyProblem(
        gp,
        lambda x, u, pd: ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - pd[0] * x[0])),
        x0=[0.3, 0.0],
        horizon=5,
        u_min=[-1.0],
        u_max=[1.0],
        n_dyn=1,
    )
    us = np.full((5, 1), 0.5)
    for k in (0.0, 2.0):
        xs = prob.ocp(mu, Sigma, p_dyn=[k]).rollout(us)
        x = np.array([0.3, 0.0])
        for _ in range(5):
            x = np.array([x[0] + 0.1 * x[1], x[1] + 0.1 * (0.5 - k * x[0])])
        np.testing.assert_allclose(xs[-1], x, rtol=1e-12)
    with pytest.raises(ValueError, match="p_dyn"):
        prob.ocp(mu, Sigma)


def test_both_solvers_find_the_same_plan():
    gp = random_gp(51)
    mu, Sigma = random_belief(52)
    ocp = _problem(gp).ocp(mu, Sigma)
    a = infoctl.solve_ilqr(ocp, np.zeros((12, 1)), tol_fun=1e-12, max_iter=200)
    b = infoctl.solve_ipopt(ocp, u_init=a.u, tol=1e-10)
    assert a.status == b.status == "converged"
    assert a.cost == pytest.approx(b.cost, rel=1e-6)
    assert not b.info["expanded"]  # the whole-trajectory GP cost stays MX (see solve_ipopt)


def test_errors_name_the_argument():
    gp = random_gp(61)
    with pytest.raises(ValueError, match="dynamics: expected a CasADi expression of shape \\(2, 1\\)"):
        infoctl.InfoEnergyProblem(gp, lambda x, u: x[0], x0=[0, 0], horizon=3, u_min=[-1], u_max=[1])
    with pytest.raises(ValueError, match="dynamics: calling it"):
        infoctl.InfoEnergyProblem(gp, lambda x, u: x[5], x0=[0, 0], horizon=3, u_min=[-1], u_max=[1])
    with pytest.raises(ValueError, match="x0: the GP's inputs are the first 2 states"):
        infoctl.InfoEnergyProblem(gp, lambda x, u: x, x0=[0], horizon=3, u_min=[-1], u_max=[1])
    with pytest.raises(ValueError, match="info_weight"):
        _problem(gp, info_weight=0.0)
    with pytest.raises(ValueError, match="u_max: expected 1 values"):
        _problem(gp, u_max=[1.0, 2.0])


def test_fitc_with_every_training_point_inducing_is_the_full_gp():
    # FITC's Q = K_nm K_mm^-1 K_mn equals K when the inducing inputs are the training inputs:
    # the problem on that sparse GP must give the full GP's reference MI (jitter 1e-10).
    from infoctl.inference.sparse_gp import SparseGaussianProcess

    gp = random_gp(71)
    mu, Sigma = random_belief(72)
    sgp = SparseGaussianProcess.from_hyperparameters(
        gp.X, gp.Theta, gp.Y, gp.lengthscales, gp.signal_std, gp.noise_std, gp.N, 0, 1e-10
    )
    prob = _problem(sgp)
    xs = np.random.default_rng(73).uniform(-1.5, 1.5, (6, 2))
    ref = np.array([mutual_information_naive(gp, x, mu, Sigma) for x in xs])
    np.testing.assert_allclose(prob.mutual_information(xs, mu, Sigma), ref, rtol=1e-6)
    sol = infoctl.solve_ilqr(prob.ocp(mu, Sigma), np.zeros((12, 1)))
    assert sol.status == "converged"
