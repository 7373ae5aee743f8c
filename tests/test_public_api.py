"""The package's public faces: the top-level docstring names every subpackage, ``critics`` exports its reward models
and their registry, and test helpers live in ``torchrl_d2r.testing``, which no library module imports."""
from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
from pathlib import Path

import torchrl_d2r

PACKAGE = Path(torchrl_d2r.__file__).parent
TESTS = Path(__file__).parent


def test_the_package_docstring_names_every_subpackage_and_module():
    names = [m.name for m in pkgutil.iter_modules(torchrl_d2r.__path__)]
    assert {"envs", "data", "vlm", "critics", "transforms", "optim", "objectives", "testing"} <= set(names)
    missing = [n for n in names if f":mod:`torchrl_d2r.{n}`" not in torchrl_d2r.__doc__]
    assert not missing, f"torchrl_d2r/__init__.py's docstring does not name {missing}"


def test_critics_exports_every_reward_model_and_the_registry():
    import torchrl_d2r.critics as critics
    from torchrl_d2r.critics.base import RewardModel

    defined = set()
    for info in pkgutil.iter_modules(critics.__path__):
        module = importlib.import_module(f"torchrl_d2r.critics.{info.name}")
        defined |= {name for name, obj in vars(module).items() if inspect.isclass(obj)
                    and issubclass(obj, RewardModel) and obj.__module__ == module.__name__}
    assert {"VLMSuccessDetector", "ICLSuccessDetector", "GVLRewardModel", "RoboRewardModel",
            "RoboCLIPRewardModel"} <= defined
    assert defined <= set(critics.__all__), f"torchrl_d2r.critics does not export {defined - set(critics.__all__)}"
    for name in ("REWARD_MODELS", "make_reward_model", *critics.__all__):
        assert hasattr(critics, name), name


def test_testing_exports_resolve_and_vlm_exports_no_double():
    import torchrl_d2r.testing as testing
    import torchrl_d2r.vlm as vlm

    for name in testing.__all__:
        assert getattr(testing, name).__module__.startswith("torchrl_d2r.testing."), name
    for name in vlm.__all__:
        doc = inspect.getdoc(getattr(vlm, name)) or ""
        assert "test double" not in doc.lower(), f"torchrl_d2r.vlm.{name} is a test double: move it to testing"


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out


def test_no_library_module_imports_the_test_helpers():
    users = [str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py") if "testing" not in p.relative_to(PACKAGE).parts
             and any(m == "torchrl_d2r.testing" or m.startswith("torchrl_d2r.testing.") for m in _imports(p))]
    assert not users, f"library modules import torchrl_d2r.testing: {users}"


def test_tests_keep_no_helper_modules_of_their_own():
    """Shared doubles and envs belong in torchrl_d2r.testing; tests/ holds test modules and conftest only."""
    helpers = [p.name for p in TESTS.glob("*.py") if not p.name.startswith("test_") and p.name != "conftest.py"]
    assert not helpers, f"move {helpers} into torchrl_d2r/testing/"


def test_best_json_is_named_in_one_place():
    """``best.json`` is read by :func:`torchrl_d2r.critics.best_json.read_best_instruction` only, and named by
    :mod:`torchrl_d2r.run_files` only (every run file is: tests/test_run_files.py): no other library or recipe
    module spells the file name (each would be a second reader to keep in step)."""
    root = PACKAGE.parent
    spelled = []
    for path in [*PACKAGE.rglob("*.py"), *(root / "recipes").rglob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value == "best.json":
                spelled.append(str(path.relative_to(root)))
    assert spelled == ["torchrl_d2r/run_files.py"], spelled


def test_every_docstring_cross_reference_names_something_that_exists():
    """``:class:`~torchrl_d2r.x.Y``` and its kin, in every module of the package, resolve by import and getattr (a
    moved or renamed object leaves no reference to a name that is gone)."""
    import re

    role = re.compile(r":(?:class|func|meth|attr|data|mod|exc):`~?(torchrl_d2r(?:\.\w+)+)`")
    broken = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for ref in sorted(set(role.findall(path.read_text()))):
            parts = ref.split(".")
            for cut in range(len(parts), 0, -1):  # the longest importable module prefix, then attributes
                try:
                    obj = importlib.import_module(".".join(parts[:cut]))
                except ImportError:
                    continue
                try:
                    for name in parts[cut:]:
                        obj = getattr(obj, name)
                except AttributeError:
                    broken.append(f"{ref} ({path.relative_to(PACKAGE.parent)})")
                break
    assert not broken, "docstring references to names that do not exist: " + ", ".join(broken)
