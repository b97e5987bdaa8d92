"""The package's architecture: the static import graph of every module (deferred imports
included) has no cycle, and no module outside a scenario kind's package imports it or compares a
scenario's kind to a name (kinds are found through the registry of ``infoctl.scenarios.base``)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import infoctl

ROOT = Path(infoctl.__file__).resolve().parent


def _modules() -> dict[str, Path]:
    out = {}
    for p in ROOT.rglob("*.py"):
        parts = ("infoctl", *p.relative_to(ROOT).with_suffix("").parts)
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def import_graph() -> dict[str, set[str]]:
    """module -> the infoctl modules it imports anywhere in its file (top level or deferred)."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            for t in targets:
                while t and t not in mods:  # `import infoctl.a.b` imports infoctl.a.b's module
                    t = t.rpartition(".")[0]
                if t and t != name:
                    graph[name].add(t)
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (c := visit(n)) is not None:
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m)) is not None:
            return c
    return None


def test_the_walk_finds_a_planted_cycle():
    # The checker itself: a cycle through a deferred import is found, a DAG passes.
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_import_graph_has_no_cycle():
    graph = import_graph()
    assert len(graph) > 20 and sum(map(len, graph.values())) > 50  # it did read the package
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_the_package_has_its_layers():
    mods = set(_modules())
    for m in (
        "infoctl.solvers.lqr",
        "infoctl.solvers.ilqr",
        "infoctl.solvers.augmented_lagrangian",
        "infoctl.solvers.shooting",
        "infoctl.inference.gp",
        "infoctl.inference.information",
        "infoctl.scenarios.base",
        "infoctl.scenarios.arm",
        "infoctl.scenarios.finger",
    ):
        assert m in mods, m


def test_nothing_outside_a_kind_names_it():
    graph = import_graph()
    kinds = [
        m
        for m in graph
        if re.fullmatch(r"infoctl\.scenarios\.[a-z_]+", m)
        and (ROOT / "scenarios" / m.split(".")[-1]).is_dir()
    ]
    assert {"infoctl.scenarios.arm", "infoctl.scenarios.finger"} <= set(kinds)
    for m, deps in graph.items():
        for k in kinds:
            if m == k or m.startswith(k + "."):
                continue
            assert not any(d == k or d.startswith(k + ".") for d in deps), f"{m} imports {k}"
    compare = re.compile(
        r"""\bkind\s*[!=]=\s*["']|["']\s*[!=]=\s*[a-z_.]*\bkind\b|(config|c)\[["'](arm|finger)["']\]"""
    )
    for m, path in _modules().items():
        if any(m == k or m.startswith(k + ".") for k in kinds):
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            assert not compare.search(line.replace("f.kind", "")), f"{path.name}:{i}: {line.strip()}"


def test_no_private_name_is_imported_across_modules():
    for m, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module != "__future__":
                bad = [a.name for a in node.names if a.name.startswith("_") and a.name != "__version__"]
                assert not bad, f"{m} imports {bad} from {node.module}"


def test_the_cli_offers_the_loops_solvers_and_controllers():
    from infoctl import cli, recognition

    assert tuple(cli.SOLVER_NAMES) == tuple(recognition.SOLVERS)
    assert tuple(cli.CONTROLLER_NAMES) == tuple(recognition.CONTROLLERS)
