"""The plain measures of the code's shape (issue 15): no function over 80 lines outside the
listed ones (each with the reason in pyproject.toml's ruff per-file-ignores), no import
cycle among canest's modules (imports at module level; those inside a function run when it is
called, after every module has loaded), and no module that reads another's private
attributes (outside the listed ones)."""

from __future__ import annotations

import ast
from functools import cache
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


@cache
def _source(path: Path) -> str:
    return path.read_text(encoding="utf-8")


@cache
def _tree(path: Path) -> ast.Module:
    """The parsed module (once per test session: the shape tests share it)."""
    return ast.parse(_source(path))


def _functions(path: Path):
    tree = _tree(path)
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
        for node in _tree(path).body:  # module level only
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
            raise AssertionError("import cycle: " + " -> ".join([*path[path.index(name) :], name]))
        if name in done:
            return
        for dep in sorted(graph[name]):
            visit(dep, [*path, name])
        done.add(name)

    for name in sorted(graph):
        visit(name, [])
    assert len(done) == len(graph) > 50


# --- no module reads another's private attributes ---------------------------------------------

PRIVATE_OK = {  # attribute names with a leading underscore that are public API
    "_asdict": "namedtuple's API (underscored so as not to clash with the fields)",
    "_fields": "namedtuple's API",
    "_replace": "namedtuple's API",
    "_make": "namedtuple's API",
}
PRIVATE_LISTED = {  # file:expression -> why it may read (or set) another's private attribute
    "tools/bench_service.py:os._exit": "a forked child's documented exit (no parent cleanup)",
    "tools/bench_service.py:bus._is_filtered": "a python-can SocketCAN bus around a Unix "
    "socketpair (hostloop): python-can has no constructor for a socket it did not open",
    "tools/bench_service.py:bus._filters": "as bus._is_filtered",
    "tools/bench_service.py:bus._is_shutdown": "as bus._is_filtered",
}


def _python_files() -> list[Path]:
    """canest's modules, tools/'s Python scripts (with or without a .py suffix)."""
    out = sorted((ROOT / "canest").rglob("*.py"))
    for path in sorted((ROOT / "tools").iterdir()):
        if path.suffix == ".py" or (
            path.is_file() and not path.suffix and _source(path).startswith("#!/usr/bin/env python")
        ):
            out.append(path)
    return out


def _own_names(tree: ast.AST) -> set[str]:
    """The names a module defines itself: its functions, classes and assigned names, and the
    attributes its methods set on self or cls (a module may read its own objects' private
    attributes, e.g. another instance's in a comparison)."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif (
            isinstance(node, ast.Attribute)
            and isinstance(node.ctx, ast.Store)
            and isinstance(node.value, ast.Name)
            and node.value.id in ("self", "cls")
        ):
            names.add(node.attr)
    return names


def _private_reads(tree: ast.Module, rel: str) -> list[str]:
    """Each `X._name` (not a dunder; X anything but `self` or `cls`) in `tree` whose name the
    module does not define itself, as `rel:expression`; getattr/setattr/hasattr with such a
    name too."""
    own = _own_names(tree)
    found = []
    for node in ast.walk(tree):
        name = None
        if isinstance(node, ast.Attribute):
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            name = node.attr
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "setattr", "hasattr")
            and len(node.args) >= 2
            and isinstance(node.args[1], ast.Constant)
            and isinstance(node.args[1].value, str)
        ):
            name = node.args[1].value
        if name is None or not name.startswith("_") or name.startswith("__"):
            continue
        if name not in PRIVATE_OK and name not in own:
            found.append(f"{rel}:{ast.unparse(node)}")
    return found


def test_no_module_reads_another_modules_private_attributes():
    files = _python_files()
    found = {
        hit
        for path in files
        for hit in _private_reads(_tree(path), path.relative_to(ROOT).as_posix())
    }
    assert len(files) > 60
    assert found <= set(PRIVATE_LISTED), sorted(found - set(PRIVATE_LISTED))


def test_the_private_attribute_rule_finds_another_objects_field_and_spares_own_names():
    # GIVEN sources that read another object's private field, or their own objects'
    cases = {
        "svc._next_step + self._x + obj.__class__ + t._asdict()": ["m:svc._next_step"],
        "getattr(svc, '_outputs') + getattr(svc, 'dt')": ["m:getattr(svc, '_outputs')"],
        "class A:\n    def __init__(self):\n        self._n = 0\n\n"
        "    def same(self, other):\n        return other._n == self._n\n": [],
    }
    for source, want in cases.items():
        # WHEN the rule reads them THEN it finds exactly the reads of another's private field
        assert _private_reads(ast.parse(source), "m") == want, source
