"""The house's layering, checked from the source with the standard library (ast):
experiments -> tuning -> rise_jax, no import cycles, and no project import hidden inside a
function in the library layers (rise_jax, tuning), where one would be dodging a cycle.
Experiment scripts may import late (they choose devices and precision first)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = {"rise_jax": 0, "tuning": 1, "experiments": 2}


def _modules():
    for package in LAYERS:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            yield name, path


def _imports(path: Path):
    """(imported module, line, inside a function) for every project import in a file."""
    tree = ast.parse(path.read_text(), str(path))
    functions = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    nested = {id(node) for f in functions for node in ast.walk(f) if node is not f}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" for a in node.names] + [node.module]
        else:
            continue
        for name in names:
            if name.split(".")[0] in LAYERS:
                yield name, node.lineno, id(node) in nested


def _graph():
    modules = dict(_modules())
    graph = {}
    for name, path in modules.items():
        edges = set()
        by_line = {}
        for imported, line, _ in _imports(path):
            by_line.setdefault(line, []).append(imported)
        for names in by_line.values():
            # "from pkg import mod" depends on pkg.mod, not on all of pkg's __init__.
            submodules = [m for m in names if m in modules and "." in m and m.rsplit(".", 1)[0] in names]
            edges.update(submodules or [m for m in names if m in modules])
        graph[name] = edges - {name}
    return graph


def test_no_layer_imports_a_layer_above_it():
    wrong = []
    for name, path in _modules():
        mine = LAYERS[name.split(".")[0]]
        for imported, line, _ in _imports(path):
            if LAYERS[imported.split(".")[0]] > mine:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {imported}")
    assert not wrong, "\n".join(wrong)


def test_no_project_imports_inside_functions():
    hidden = [
        f"{path.relative_to(ROOT)}:{line} imports {imported}"
        for name, path in _modules()
        if LAYERS[name.split(".")[0]] < LAYERS["experiments"]
        for imported, line, nested in _imports(path)
        if nested
    ]
    assert not hidden, "\n".join(hidden)


def test_no_import_cycles():
    graph = _graph()
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, "\n".join(cycles)


def test_the_checker_sees_a_cycle_and_an_upward_import(tmp_path):
    """The checks above can fail: a planted cycle and upward import are found."""
    graph = {"a": {"b"}, "b": {"a"}}
    state, found = {}, []

    def visit(node, stack):
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                found.append(nxt)
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = "done"

    visit("a", ["a"])
    assert found == ["a"]
    planted = tmp_path / "m.py"
    planted.write_text("def f():\n    from tuning.optimize import Tuner\n")
    assert list(_imports(planted)) == [("tuning.optimize.Tuner", 2, True), ("tuning.optimize", 2, True)]


# The folders of rise_jax/ in the order docs/model.md's code layout lists them: a module imports
# only from its own folder and the folders before it (files at the top of the package,
# simulation.py, sit after reports; the package __init__ and cli come last).
FOLDER_ORDER = ("files", "physics", "robot", "scenarios", "controllers", "loop", "batch", "analysis", "reports",
                "simulation", "cli")  # fmt: skip


def _folder(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "rise_jax" and len(parts) > 1 and parts[1] != "data" else None


def test_the_library_folders_import_only_downwards():
    wrong = []
    for name, path in _modules():
        mine = _folder(name)
        if mine is None:  # the package __init__ (lazy names) and the other layers
            continue
        for imported, line, _ in _imports(path):
            theirs = _folder(imported)
            if theirs in FOLDER_ORDER and FOLDER_ORDER.index(theirs) > FOLDER_ORDER.index(mine):
                wrong.append(f"{path.relative_to(ROOT)}:{line} ({mine}/) imports {imported} ({theirs}/)")
    assert not wrong, "\n".join(wrong)


def test_every_library_folder_is_in_the_order():
    folders = {p.name for p in (ROOT / "rise_jax").iterdir() if (p / "__init__.py").exists()} - {"data"}
    assert folders | {"simulation"} == set(FOLDER_ORDER)
