"""The benchmark (infoctl.bench): its text and figure from a quick result (timings never asserted)."""

from conftest import small_gp

from infoctl.inference.information import information_model


def test_bench_quick_tiny(tmp_path):
    from infoctl import bench

    gp = small_gp(5)
    m = information_model(gp)
    # run_bench needs a scenario file; its pieces are exercised here on the tiny GP
    t = bench._mi_derivative_fn(m, 4)
    assert t.n_out() == 3
    res = {
        "quick": True,
        "scenario": "tiny",
        "N": gp.N,
        "T": 4,
        "dt": 0.01,
        "mi": {
            "naive_per_state_s": 1.0,
            "fast_single_state_s": 0.1,
            "fast_per_state_s": 0.01,
            "speedup": 100.0,
            "speedup_single_state": 10.0,
        },
        "trajectory": {
            "per_stage": {"derivatives_s": 1.0, "costs_s": 1.0},
            "fast": {"derivatives_s": 0.5, "costs_s": 0.1},
            "speedup_derivatives": 2.0,
            "speedup_costs": 10.0,
        },
        "plans": {
            "ilqr": {
                "fast": {
                    "plan_s": 1.0,
                    "plan_min_s": 0.75,
                    "rtf": 1.0,
                    "iterations": 3,
                    "status": "converged",
                }
            }
        },
        "scaling": [
            {"N": gp.N, "T": 4, "derivatives_s": 0.1, "costs_s": 0.01},
            {
                "N": gp.N,
                "T": 4,
                "dt": 0.01,
                "series": "fixed dt",
                "derivatives_s": 0.1,
                "costs_s": 0.01,
                "ilqr_plan_s": 0.2,
                "ilqr_iterations": 5,
                "ilqr_status": "max_iterations",
                "ilqr_cost": 1.5,
            },
        ],
        "peak_mb": 10.0,
        "total_s": 1.0,
    }
    text = bench.format_bench(res)
    assert "iLQR" in text and "(iLQR max_iterations)" in text
    assert "fastest" in text and "0.75s" in text  # the fastest of the timed solves, next to the median
    # the full run's finger section, with its FITC plan
    plan = {"plan_s": 2.0, "rtf": 2.0, "iterations": 20, "status": "converged"}
    res["finger"] = {
        "N": 40,
        "T": 10,
        "derivatives_s": 0.05,
        "costs_s": 0.01,
        "ilqr": plan,
        "sparse": {
            "gp": "FITC M=12",
            "derivatives_s": 0.01,
            "ilqr": plan | {"plan_s": 0.5, "rtf": 0.5},
            "plan_vs_full": 0.25,
            "mi_vs_full_rel_sum": 0.03,
        },
    }
    text = bench.format_bench(res)
    assert "finger, FITC M=12" in text and "0.25x the full plan" in text and "3.0 % (sum)" in text
    bench.plot_bench(res, tmp_path / "b.png")
    assert (tmp_path / "b.png").exists()


def test_plan_reports_the_median_solve_with_its_own_timings(monkeypatch):
    """plan_s and the timings split come from one solve (the median), so the split's shares of
    plan_s add up; a split from another solve than the timed one could exceed 100 %."""
    from types import SimpleNamespace

    from infoctl import bench
    from infoctl.solvers import ilqr

    walls = iter([9.0, 2.0, 1.0, 3.0])  # the first (building) solve, then three timed ones

    def fake_solve(ocp, u0, **kw):
        w = next(walls)
        return SimpleNamespace(
            wall_time_s=w, iterations=1, status="converged", cost=w, timings={"backward": w / 2}
        )

    monkeypatch.setattr(ilqr, "solve_ilqr", fake_solve)
    solver = {"max_iter": 1, "ilqr_tol_fun": 1e-3, "ilqr_mu_al": 1.0, "ilqr_al_tol_init": 1.0}
    solver |= {"ilqr_al_tol_factor": 0.1, "ilqr_regularization": "control", "ilqr_lambda_factor": 10.0}
    scenario = SimpleNamespace(
        plan_ocp=lambda belief, n: SimpleNamespace(horizon=10),
        prior=lambda: None,
        u_init=lambda: None,
        dt=0.1,
        config={"solver": solver},
    )
    out = bench.time_plan(scenario, "ilqr", reps=3)
    assert out["plan_s"] == 2.0 and out["cost"] == 2.0  # the median of 2.0, 1.0, 3.0, not the last
    assert out["timings"]["backward"] == 1.0  # that solve's own split
    assert out["plan_min_s"] == 1.0 and out["first_call_s"] >= 0.0
