"""fatrop's cost history (it calls no iteration callback and reports no objective per iteration):
the objective at every iterate, checked against fatrop's own iteration log."""

from __future__ import annotations

import re

import numpy as np
from test_fatrop_callbacks import _problem

from infoctl.solvers.shooting import solve_fatrop


def _logged_objectives(text: str) -> list[float]:
    """The objective column of fatrop's iteration table (``iter objective inf_pr ...``)."""
    out = {}
    for line in text.splitlines():
        m = re.match(r"\s*(\d+)\s+([-+]?\d\.\d+e[-+]\d+)\s+\d", line)
        if m:
            out[int(m.group(1))] = float(m.group(2))
    return [out[k] for k in sorted(out)]


def test_the_history_is_the_objective_of_every_iterate_in_fatrops_log(capfd):
    ocp = _problem()
    s = solve_fatrop(ocp, u_init=np.zeros((8, 1)), expand=False, verbose=True)
    logged = _logged_objectives(capfd.readouterr().out)
    assert s.converged and s.iterations >= 3
    assert len(logged) == s.iterations + 1 == len(s.cost_history)
    # the log prints 9 significant digits
    np.testing.assert_allclose(s.cost_history, logged, rtol=1e-8, atol=0)
    assert abs(s.cost_history[-1] - s.cost) <= 1e-12 * abs(s.cost)
    # a second solve starts its own history
    again = solve_fatrop(ocp, u_init=np.zeros((8, 1)), expand=False)
    assert again.cost_history == s.cost_history
