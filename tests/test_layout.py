"""The package's layering (README, "Layout"): every module imports only its own wing and the
wings below it, so there is no import cycle and no arrow from a lower layer to a higher one.
Lazy imports inside functions count too."""

from __future__ import annotations

import ast
import re

import pytest
from conftest import ROOT

#: wings from the bottom up; a module may import modules of its own rank or below
RANKS = [
    {"cdr", "cdr.errors", "cdr.io", "cdr.device", "cdr.seeds", "cdr.classes", "cdr.workers"},
    {"cdr.data"},
    {"cdr.synthetic"},
    {"cdr.models"},
    {"cdr.method"},
    {"cdr.training"},
    {"cdr.inference"},
    {"cdr.experiment"},
    {"cdr.bench"},
]
#: the modules outside cdr.experiment allowed to use Hydra: the simulator's preset loader
#: composes a data preset with Hydra's compose API (no experiment code), and the fast-path
#: benchmark runs jobs
HYDRA_OUTSIDE_EXPERIMENT = {"cdr.synthetic.presets", "cdr.bench.fast_path"}


def _module_name(path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _rank(module: str) -> int:
    for rank, wings in enumerate(RANKS):
        if any(module == w or (w != "cdr" and module.startswith(w + ".")) for w in wings):
            return rank
    raise AssertionError(f"{module}: not in any wing of tests/test_layout.py RANKS")


def _imports(path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
    return found


def _modules():
    return {_module_name(p): p for p in sorted((ROOT / "cdr").rglob("*.py"))}


def test_every_module_belongs_to_a_wing():
    for module in _modules():
        _rank(module)


def test_no_import_goes_up_a_layer():
    upward = []
    for module, path in _modules().items():
        for target in _imports(path):
            if target.split(".")[0] == "cdr" and _rank(target) > _rank(module):
                upward.append(f"{module} -> {target}")
    assert upward == []


def test_only_the_experiment_wing_knows_hydra():
    users = {module for module, path in _modules().items()
             if any(t.split(".")[0] in ("hydra", "omegaconf") for t in _imports(path))}
    outside = {m for m in users if not m.startswith("cdr.experiment")}
    assert outside <= HYDRA_OUTSIDE_EXPERIMENT | {"cdr.synthetic.params"}, sorted(outside)


def test_no_import_cycle():
    graph = {module: {t for t in _imports(path) if t in _modules()}
             for module, path in _modules().items()}
    state: dict[str, int] = {}

    def visit(node, trail):
        state[node] = 1
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                raise AssertionError("import cycle: " + " -> ".join(trail + [nxt]))
            if nxt not in state:
                visit(nxt, trail + [nxt])
        state[node] = 2

    for module in graph:
        if module not in state:
            visit(module, [module])


#: the size a module or a function may reach before it holds more than one concern
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 450, 80


def test_modules_and_functions_stay_small():
    too_long = []
    for module, path in _modules().items():
        text = path.read_text()
        if len(text.splitlines()) > MAX_MODULE_LINES:
            too_long.append(f"{module}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    too_long.append(f"{module}.{node.name}: {lines} lines")
    assert too_long == []


def test_every_choice_is_checked_by_the_one_helper():
    # "key: must be one of a, b; got 'x'" is spelled once, by cdr.errors.check_choice
    from cdr.errors import check_choice

    with pytest.raises(ValueError, match=r"^protocol.split: must be one of authors, clean; "
                                         r"got 'mine'$"):
        check_choice("protocol.split", "mine", ("authors", "clean"))
    spelled = [module for module, path in _modules().items()
               if module != "cdr.errors" and re.search(r"(must be|expected) one of",
                                                       path.read_text())]
    assert spelled == []
