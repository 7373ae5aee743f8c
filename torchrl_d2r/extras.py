"""The optional parts of the package and the extra that installs each: one clear ``ImportError`` where one is missing.

The core install (``pip install torchrl_d2r``) is what the critic, the reward transform, the optimizer and the demo
reader need. The simulators and the rest are extras (``pyproject.toml``): a module that needs one calls
:func:`require` before its import, so a user without it reads which extra to install, not a bare
``ModuleNotFoundError`` from deep inside a function.
"""
from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["EXTRAS", "MissingExtraError", "is_missing", "require"]

#: top-level module -> the extra that installs it
EXTRAS: dict[str, str] = {"metaworld": "metaworld", "mujoco": "metaworld", "robosuite": "robomimic",
                          "h5py": "robomimic", "ray": "ray", "hydra": "recipes"}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra that installs it."""


def is_missing(err: ModuleNotFoundError, top: str) -> bool:
    """Whether ``err`` says the package ``top`` itself is not installed (not something it imports)."""
    return (err.name or "").split(".")[0] == top


def require(module: str, *, what: str) -> ModuleType:
    """Imports ``module`` (e.g. ``"metaworld.policies"``) or raises :class:`MissingExtraError` naming its extra.

    Args:
        module: the module to import.
        what: what needs it, for the message (e.g. ``"MetaWorld tasks"``).

    Examples:
        >>> require("json", what="a test").__name__
        'json'
        >>> try:
        ...     require("no_such_module_xyz", what="a test")
        ... except MissingExtraError as err:
        ...     print(err)
        a test needs no_such_module_xyz, which is not installed: pip install no_such_module_xyz
    """
    top = module.split(".")[0]
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as err:
        if not is_missing(err, top):  # something the module imports is missing: not ours to rename
            raise
        extra = EXTRAS.get(top)
        fix = f'pip install "torchrl_d2r[{extra}]"' if extra else f"pip install {top}"
        raise MissingExtraError(f"{what} needs {top}, which is not installed: {fix}") from err
