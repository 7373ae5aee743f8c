"""The package's layers (issue 18 §1): which subpackage may import which, read from the source with ``ast``.

Every import counts, including those inside functions (a lazy import is still a dependency, and the
envs -> critics -> data -> envs cycle of before was made of lazy ones). A new edge must be added to ALLOWED on
purpose; an edge that closes a cycle is refused whatever the table says.
"""
from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

import torchrl_d2r

# the imported package's own files: the source tree here, the installed wheel in scripts/test_bounds.sh
PACKAGE = Path(torchrl_d2r.__file__).resolve().parent
DOCS = Path(__file__).resolve().parents[1] / "docs"

#: unit -> the units it may import. A unit is a subpackage or a top-level module of torchrl_d2r.
ALLOWED: dict[str, set[str]] = {
    "frame_indices": set(),  # the frame-index rule: dependency-free on purpose
    "extras": set(),  # which extra installs an optional dependency: dependency-free
    "run_files": set(),  # an optimize run directory's file names and JSON files: dependency-free (issue 39 §3)
    "vlm": set(),
    "objectives": set(),
    "critics": {"vlm", "frame_indices", "run_files"},
    "envs": {"extras", "frame_indices"},
    "transforms": {"critics", "vlm"},
    "data": {"envs", "extras", "frame_indices"},
    "testing": {"vlm", "critics", "data", "envs", "transforms"},  # test doubles (issue 18 §4)
    "optim": {"critics", "data", "run_files", "vlm"},
    # the RL layer: reward sources, collectors with trainer labeling, rollouts (evaluation, warm-up, episode log)
    "rl": {"critics", "data", "envs", "extras", "frame_indices", "run_files", "transforms", "vlm"},
    "lerobot_plugin": {"critics", "vlm"},  # the "demo2reward" LeRobot reward-model type
    "cli": {"critics", "data", "optim", "rl", "run_files", "vlm"},
}


def _unit(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None  # None: the root package (its __init__ imports nothing of ours)


def import_edges(package: Path = PACKAGE) -> dict[str, dict[str, list[str]]]:
    """unit -> imported unit -> the files that import it."""
    edges: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package)
        unit = rel.parts[0].removesuffix(".py")
        if unit == "__init__":
            continue
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module] if node.module != package.name else [f"{package.name}.{a.name}"
                                                                          for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level:
                raise AssertionError(f"{rel}: use absolute imports (torchrl_d2r.<unit>), not relative ones")
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                if name.split(".")[0] != package.name:
                    continue
                target = _unit(name)
                is_unit = target is not None and ((package / target).is_dir() or (package / f"{target}.py").exists())
                if is_unit and target != unit:  # (``from torchrl_d2r import __version__`` is the root's)
                    edges[unit][target].append(str(rel))
    return edges


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of ``graph`` as a list of nodes (first repeated last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_find_cycle_finds_the_old_envs_critics_data_cycle():
    old = {"envs": {"critics"}, "critics": {"data", "vlm"}, "data": {"envs"}, "vlm": set()}
    assert find_cycle(old) == ["critics", "data", "envs", "critics"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_allowed_table_has_no_cycle():
    assert find_cycle(ALLOWED) is None


def test_imports_follow_the_allowed_edges():
    edges = import_edges()
    units = {p.name.removesuffix(".py") for p in PACKAGE.iterdir()
             if (p.is_dir() and (p / "__init__.py").exists()) or (p.suffix == ".py" and p.name != "__init__.py")}
    missing = sorted(units - set(ALLOWED))
    assert not missing, f"new units {missing}: add them to ALLOWED in {Path(__file__).name} with what they import"
    bad = {f"{src} -> {dst}": sorted(set(files)) for src, dsts in edges.items() for dst, files in dsts.items()
           if dst not in ALLOWED.get(src, set())}
    assert not bad, ("imports outside the allowed layers (add the edge to ALLOWED on purpose, if it closes no "
                     f"cycle): {bad}")
    cycle = find_cycle({src: set(dsts) for src, dsts in edges.items()})
    assert cycle is None, f"import cycle between subpackages: {' -> '.join(cycle)}"


def test_the_allowed_table_is_tight():
    """Every allowed edge is used: an edge nobody takes would let the next import in without a decision."""
    edges = import_edges()
    unused = {src: sorted(allowed - set(edges.get(src, {}))) for src, allowed in ALLOWED.items()
              if allowed - set(edges.get(src, {}))}
    assert not unused, f"allowed but unused (remove them from ALLOWED): {unused}"


def test_the_frame_index_rule_imports_nothing_of_the_package():
    tree = ast.parse((PACKAGE / "frame_indices.py").read_text())
    imported = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert all(isinstance(n, ast.ImportFrom) and n.module == "__future__" for n in imported)


@pytest.mark.parametrize("edge", [("envs", "critics"), ("critics", "data")])
def test_the_edges_of_the_old_cycle_are_gone(edge):
    src, dst = edge
    assert dst not in import_edges().get(src, {}), f"{src} imports {dst} again: {import_edges()[src][dst]}"


def test_reading_demos_imports_no_vlm():
    """``import torchrl_d2r.data`` loads the data layer alone: not the transforms, the VLM backends, the reward
    models or the optimizer (demos are read and written without them)."""
    import subprocess
    import sys

    code = ("import sys, torchrl_d2r.data; print(' '.join(sorted(k for k in sys.modules "
            "if k.startswith('torchrl_d2r'))))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    heavy = [m for m in loaded if m.split(".")[1:2] and m.split(".")[1] in ("vlm", "critics", "optim", "objectives",
                                                                             "transforms", "rl")]
    assert heavy == [], loaded
    assert len(loaded) <= 12, loaded  # the package, data (its modules), frame_indices, extras


def module_edges(package: Path = PACKAGE) -> dict[str, set[str]]:
    """module -> the package's modules it imports (every import, at any depth), by dotted name.

    ``from torchrl_d2r.vlm import X`` counts as an import of ``torchrl_d2r.vlm`` (the subpackage's
    ``__init__``), and ``from torchrl_d2r.vlm import tiny`` of ``torchrl_d2r.vlm.tiny``."""
    modules = {".".join((package.name, *p.relative_to(package).with_suffix("").parts)).removesuffix(".__init__")
               for p in package.rglob("*.py")}
    edges: dict[str, set[str]] = defaultdict(set)
    for path in sorted(package.rglob("*.py")):
        src = ".".join((package.name, *path.relative_to(package).with_suffix("").parts)).removesuffix(".__init__")
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module in modules:
                subs = [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in modules]
                edges[src].update(subs or [node.module])
            elif isinstance(node, ast.Import):
                edges[src].update(a.name for a in node.names if a.name in modules)
        edges[src].discard(src)
    return edges


def test_no_import_cycle_between_modules():
    """No circle at any depth, a subpackage's own modules included (a package's ``__init__`` re-exporting its
    modules is not a circle: the modules must not import their own package's ``__init__``)."""
    edges = module_edges()
    # (the root package's __init__ imports nothing of ours: ``from torchrl_d2r import __version__`` is fine)
    own_init = {src: sorted(d for d in dsts if src.startswith(d + ".") and d != PACKAGE.name)
                for src, dsts in edges.items()}
    own_init = {k: v for k, v in own_init.items() if v}
    assert not own_init, f"modules importing their own package's __init__ (import the module instead): {own_init}"
    cycle = find_cycle(edges)
    assert cycle is None, f"import cycle between modules: {' -> '.join(cycle)}"


def test_module_edges_see_the_old_tiny_backend_circle():
    old = {"torchrl_d2r.vlm.tiny": {"torchrl_d2r.vlm.transformers_backend"},
           "torchrl_d2r.vlm.transformers_backend": {"torchrl_d2r.vlm.tiny"}}
    assert find_cycle(old) is not None
    edges = module_edges()
    assert "torchrl_d2r.vlm.tiny" in edges["torchrl_d2r.vlm.transformers_backend"]
    assert "torchrl_d2r.vlm.transformers_backend" not in edges["torchrl_d2r.vlm.tiny"]


def test_the_architecture_page_shows_this_table():
    """docs/architecture.md's table of layers is ALLOWED, row for row."""
    page = (DOCS / "architecture.md").read_text()
    block = page.split("<!-- begin layers -->")[1].split("<!-- end layers -->")[0]
    rows = [line.split("|")[1:-1] for line in block.strip().splitlines()[2:]]
    shown = {cells[0].strip().strip("`"): {c.strip().strip("`") for c in cells[2].split(",")} - {"–"}
             for cells in rows}
    assert shown == ALLOWED


def test_function_level_imports_of_the_package_say_why():
    """An import of the package's own modules inside a function (not at the top of its module) is there for a
    reason it states in a comment on that line or just above: a heavy dependency behind it. The CLI is the one
    exception, and its docstring says why (each command loads only what it uses)."""
    import ast

    unexplained = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "cli.py":
            continue
        lines = path.read_text().splitlines()
        for fn in ast.walk(ast.parse(path.read_text())):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("torchrl_d2r"):
                    here, above = lines[node.lineno - 1], lines[node.lineno - 2].strip()
                    if "#" not in here and not above.startswith("#"):
                        unexplained.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.module}")
    assert not unexplained, "function-level imports without their reason: " + ", ".join(sorted(set(unexplained)))
    cli = (PACKAGE / "cli.py").read_text()
    assert "imports the library modules it uses inside its own function" in ast.get_docstring(ast.parse(cli))
