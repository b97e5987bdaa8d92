"""The belief factors and the online belief update with the epistemic bases built once per GP,
against the per-belief (and per-sample) triangular solves, in one process.

    .venv/bin/python scripts/bench_belief_factors.py models/arm.toml [more scenarios]

Per scenario: the CPU time of one planning-belief refresh (``InformationModel._factors`` with
the epistemic factors, median of 6 beliefs) and of ``OnlineBelief.observe`` (median over
samples 5-40 of an open-loop touch of the first object), with the bases
(``InformationModel.planning_basis``, ``feature_basis``) and with ``basis_budget = 0`` (every
basis over budget: the per-belief solves), and how far the two posteriors differ.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from infoctl.blas import limit_threads
from infoctl.inference.information import InformationModel
from infoctl.inference.online_belief import OnlineBelief
from infoctl.scenarios.base import load


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenarios", nargs="+")
    args = ap.parse_args()
    limit_threads(1)
    print(f"load average before: {os.getloadavg()}")
    for path in args.scenarios:
        sc = load(path)
        gp = sc.gp
        fast, ref = InformationModel(gp), InformationModel(gp)
        ref.basis_budget = 0
        prior = sc.prior()
        mu, S = prior.mean, prior.cov * 0.01
        for m in (fast, ref):  # the bases are built here, once
            m._factors(mu, S, np.linalg.cholesky(S), True)
        tf, tr = [], []
        for i in range(6):
            Si = S * (1 + 0.01 * i)
            Li = np.linalg.cholesky(Si)
            c = time.thread_time()
            fast._factors(mu, Si, Li, True)
            tf.append(time.thread_time() - c)
            c = time.thread_time()
            ref._factors(mu, Si, Li, True)
            tr.append(time.thread_time() - c)
        rng = np.random.default_rng(0)
        u0 = np.asarray(sc.config["planning"]["u_init"], float)
        x0 = np.asarray(sc.config["planning"]["x0"], float)
        xs, _, ys = sc.plant(sc.names[0]).execute(lambda t, x, u0=u0: u0, x0, 40, rng)
        res = {}
        for name, m in (("bases", fast), ("solves", ref)):
            gp._information_model = m  # OnlineBelief takes the GP's model
            ob = OnlineBelief(gp, prior.mean, prior.cov)
            ts = []
            for k in range(40):
                c = time.thread_time()
                ob.observe(xs[k], ys[k])
                ts.append(time.thread_time() - c)
            res[name] = (np.median(ts[5:]), ob.mean, ob.cov)
        gp._information_model = None
        (ob_f, m_f, c_f), (ob_r, m_r, c_r) = res["bases"], res["solves"]
        print(
            f"{path}: refresh CPU {1e3 * np.median(tf):.1f} ms with the bases, {1e3 * np.median(tr):.1f} ms "
            f"with the solves ({np.median(tf) / np.median(tr):.2f}); observe CPU {1e3 * ob_f:.2f} ms against "
            f"{1e3 * ob_r:.2f} ms ({ob_f / ob_r:.2f}); posterior mean difference {np.abs(m_f - m_r).max():.2e}, "
            f"covariance {np.abs(c_f - c_r).max() / np.abs(c_r).max():.2e} relative",
            flush=True,
        )
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
