"""The package's import graph has no circle: every ``import`` of a ``merge_rl`` module, at the top of
a module or inside a function, read from the source (a package's own ``__init__`` run on the way
to a submodule is not an edge: Python runs it once, before the submodule)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "merge_rl"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _exists(name: str) -> bool:
    p = ROOT.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def import_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in PACKAGE.rglob("*.py"):
        me = _module_name(path)
        edges = graph.setdefault(me, set())
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                base = node.module
                targets = [f"{base}.{a.name}" if _exists(f"{base}.{a.name}") else base for a in node.names]
            else:
                continue
            edges.update(t for t in targets if t.split(".")[0] == "merge_rl" and t != me and _exists(t))
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m) :] + [m]
            if m not in state and (found := visit(m)):
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)):
            return found
    return None


def test_the_import_graph_has_no_circle():
    graph = import_graph()
    assert "merge_rl.config" in graph and "merge_rl.objectives.registry" in graph["merge_rl.objectives"]
    cycle = _cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_the_config_imports_neither_the_learner_nor_the_env():
    """Not even the env's observation module: the config checks a name in the registry below both."""
    reach, todo = set(), ["merge_rl.config"]
    graph = import_graph()
    while todo:
        n = todo.pop()
        for m in graph.get(n, ()):
            if m not in reach:
                reach.add(m)
                todo.append(m)
    assert not {
        m
        for m in reach
        if m.startswith(("merge_rl.objectives", "merge_rl.models", "merge_rl.training", "merge_rl.envs"))
    }, sorted(reach)


def test_no_arrow_runs_up_from_the_env_the_models_the_loss_or_training_to_the_evaluation():
    """What training shares with evaluation (an episode's metrics, the statistics, the learning
    curve) lives below both."""
    graph = import_graph()
    for wing in ("merge_rl.envs", "merge_rl.models", "merge_rl.objectives", "merge_rl.training"):
        for module in (m for m in graph if m == wing or m.startswith(wing + ".")):
            up = {m for m in graph[module] if m.startswith(("merge_rl.evaluation", "merge_rl.replay"))}
            assert not up, f"{module} imports {sorted(up)}"
    assert not {m for m in graph["merge_rl.stats"]}  # no project imports at all
