"""The plain measures of the code's shape (issue 15): no function over 80 lines outside the
listed ones (each with the reason in pyproject.toml's ruff per-file-ignores), and no import
cycle among canest's modules (imports at module level; those inside a function run when it is
called, after every module has loaded)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MAX_LINES = 80
LONG = {  # function -> why it may be longer (as in pyproject.toml)
    "canest/checks.py:plan": "every rule of the per-frame path in one pass over a block",
    "canest/core/ekf/fusion.py:fuse": "the estimator's math, in the equations' order",
    "canest/core/ekf/learner.py:step": "the estimator's math, in the equations' order",
    "canest/core/ekf/learner.py:_fuse_ay": "the estimator's math, in the equations' order",
    "canest/core/ekf/model.py:step": "the estimator's math, (M1)-(M4) in order",
    "canest/core/paper.py:__init__": "the paper's parameters, in its order",
    "canest/core/paper.py:step": "the paper's scheme, eqs 9-30 in its order",
    "canest/plot.py:plot_run": "a figure: one panel after the other",
    "canest/replay/__init__.py:replay": "the replay command's options in order",
    "canest/replay/plot.py:plot_replay": "a figure: one panel after the other",
    "tools/bench_service.py:serve": "a benchmark's steps, read top to bottom",
    "tools/fleet_bench.py:main": "a benchmark's steps, read top to bottom",
    "tools/gen_fusion.py:source": "the generated source, as a template",
    "tools/limit_results.py:markdown": "a document's sections in order",
}


def _functions(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            assert node.end_lineno is not None
            yield node.name, node.end_lineno - node.lineno + 1


def test_no_function_is_over_80_lines_outside_the_listed_ones():
    long = {}
    for folder in ("canest", "tools", "tests"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for name, lines in _functions(path):
                if lines > MAX_LINES:
                    long[f"{path.relative_to(ROOT).as_posix()}:{name}"] = lines
    assert set(long) <= set(LONG), {k: v for k, v in long.items() if k not in LONG}


def _module_imports() -> dict[str, set[str]]:
    modules = {}
    for path in (ROOT / "canest").rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        modules[".".join(parts)] = path
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.parse(path.read_text(encoding="utf-8")).body:  # module level only
            if isinstance(node, ast.If):  # (TYPE_CHECKING blocks import nothing at run time)
                continue
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            deps |= {t for t in targets if t in modules and t != name}
        graph[name] = deps
    return graph


def test_canest_has_no_import_cycle():
    graph = _module_imports()
    done: set[str] = set()

    def visit(name: str, path: list[str]) -> None:
        if name in path:
            raise AssertionError("import cycle: " + " -> ".join([*path[path.index(name):], name]))
        if name in done:
            return
        for dep in sorted(graph[name]):
            visit(dep, [*path, name])
        done.add(name)

    for name in sorted(graph):
        visit(name, [])
    assert len(done) == len(graph) > 50
