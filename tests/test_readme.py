"""The README's Python API example runs as written (its first part: the user's own problem)."""

from __future__ import annotations

from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs():
    text = README.read_text()
    block = text.split("```python", 1)[1].split("```", 1)[0]
    # The rest of the block uses the caller's data (X, Theta, Y, ...): only the own-problem part.
    code = block.split("# The GP observation model", 1)[0]
    env: dict = {}
    exec(compile(code, str(README), "exec"), env)  # noqa: S102 - the project's own README
    a, b, c, d = env["a"], env["b"], env["c"], env["d"]
    assert a.status == b.status == c.status == d.status == "converged"
    assert abs(a.cost - b.cost) < 1e-5 * abs(a.cost)
