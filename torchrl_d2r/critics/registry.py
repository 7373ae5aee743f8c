"""Reward models by name: one registered, typed config per model, read by the CLI, the recipes and the reward env.

Each reward model is a dataclass config (its options, as keyword-only fields) registered under one or more names
with :func:`register_reward_model` — LeRobot's ``RewardModelConfig`` pattern. The config declares what the model
reads from its caller (:attr:`RewardModelConfig.text`, :attr:`~RewardModelConfig.demos`,
:attr:`~RewardModelConfig.needs_backend`) and builds the model (:meth:`RewardModelConfig.build`), so that
``d2r evaluate --reward-model``, the recipes' ``reward.model`` and
:func:`~torchrl_d2r.rl.reward_sources.make_reward_env` need no per-model code. Adding a reward model is one module
with its config class decorated by :func:`register_reward_model`, plus its module name in
:data:`BUILTIN_MODULES` (or an import of that module before use, for a model outside the package).

Examples:
    >>> from torchrl_d2r.critics.registry import reward_model_config, reward_model_names
    >>> "vlm-sd" in reward_model_names()
    True
    >>> reward_model_config("vlm-sd-final-frame")
    VLMSDConfig(name='vlm-sd-final-frame', threshold=None, num_frames=1, reasoning=False, real_robot=False)
"""
from __future__ import annotations

import abc
import dataclasses
import importlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from torchrl_d2r.critics.base import RewardModel
from torchrl_d2r.critics.presets import resolve_instruction
from torchrl_d2r.vlm.base import VLMBackend

__all__ = ["REWARD_MODELS", "BUILTIN_MODULES", "RewardModelConfig", "RegisteredRewardModel",
           "register_reward_model", "reward_model_names", "get_reward_model", "reward_model_config",
           "make_reward_model"]

#: the package's reward-model modules: imported (and so registered) on the first registry lookup.
BUILTIN_MODULES = (
    "torchrl_d2r.critics.success_detector",
    "torchrl_d2r.critics.icl",
    "torchrl_d2r.critics.gvl",
    "torchrl_d2r.critics.roboreward",
    "torchrl_d2r.critics.roboclip",
    "torchrl_d2r.critics.topreward",
)


@dataclass(kw_only=True)
class RewardModelConfig(abc.ABC):
    """A reward model's options, and what it reads from whoever builds it.

    Subclasses are dataclasses whose fields are the model's options (read by name from a recipe's ``reward``
    config or the CLI's flags) and which declare the class attributes below: each of them, with an allowed value,
    checked when the subclass is defined (``__init_subclass__``; a subclass of a subclass inherits its parent's).
    No base default stands in for a model that forgot to say what it reads.

    Class attributes (what the model reads):
        text: ``"instruction"`` — an (optimizable) instruction, by default the paper's generic one
            (:meth:`default_text`); ``"task"`` — the task description.
        demos: ``"none"``; ``"one"`` — one demo (in context, or the target video), ``demo_index`` in the
            recipes; ``"all"`` — that one plus every demo (e.g. a normalization).
        needs_backend: whether it runs on a VLM backend (``reward.critic`` / ``--critic``).

    Keyword Args:
        threshold: the decision threshold (``None``: the model's own).
    """

    text: ClassVar[Literal["instruction", "task"]]
    demos: ClassVar[Literal["none", "one", "all"]]
    needs_backend: ClassVar[bool]

    #: the declared class attributes and their allowed values
    CONTRACT: ClassVar[dict[str, tuple]] = {"text": ("instruction", "task"), "demos": ("none", "one", "all"),
                                            "needs_backend": (True, False)}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        for attr, allowed in RewardModelConfig.CONTRACT.items():
            declared = [c for c in cls.__mro__ if c is not RewardModelConfig and attr in vars(c)]
            if not declared:
                raise TypeError(f"{cls.__qualname__}: a reward model config declares what it reads; set the class "
                                f"attribute {attr!r} to one of {allowed} (see RewardModelConfig).")
            value = vars(declared[0])[attr]
            if not any(value is a or (type(value) is type(a) and value == a) for a in allowed):
                raise TypeError(f"{cls.__qualname__}.{attr} = {value!r}: use one of {allowed}.")

    name: str = field(default="", init=False)  # the registered name it was made under (set by the registry)
    threshold: float | None = None

    @classmethod
    def options(cls) -> tuple[str, ...]:
        """The option names this config takes."""
        return tuple(f.name for f in dataclasses.fields(cls) if f.init)

    @property
    def reads(self) -> tuple[str, ...]:
        """What the model reads: its text (``instruction`` or ``task``), ``demo`` / ``demos``, ``backend``."""
        demos = {"none": (), "one": ("demo",), "all": ("demo", "demos")}[self.demos]
        return (self.text, *demos, *(("backend",) if self.needs_backend else ()))

    def default_text(self, task_text: str) -> str:
        """The text the model reads when none is given: the task description (the baselines' input)."""
        return task_text

    def _kw(self) -> dict[str, Any]:  # the model's own default threshold unless one was given
        return {} if self.threshold is None else {"threshold": self.threshold}

    @abc.abstractmethod
    def build(self, *, backend: VLMBackend | None, instruction: str | None, demo: np.ndarray | None = None,
              demos: Sequence[np.ndarray] | None = None) -> RewardModel:
        """The reward model.

        Keyword Args:
            backend: the VLM (``None`` for a model with ``needs_backend = False``).
            instruction: the text it reads (an instruction or the task description, see :attr:`text`).
            demo: one demo's frames ``uint8 [T, H, W, 3]`` (for ``demos`` in ``"one"``, ``"all"``).
            demos: every demo's frames (for ``demos = "all"``; default ``[demo]``).
        """

    def _need_demo(self, demo) -> np.ndarray:
        if demo is None:
            raise ValueError(f"the {self.name or type(self).__name__} reward model needs a demonstration "
                             "(demo=frames of one demo).")
        return demo


@dataclass(frozen=True)
class RegisteredRewardModel:
    """One registry entry: ``name``, its one-line ``description``, its config class and that name's defaults."""

    name: str
    description: str
    config_class: type[RewardModelConfig]
    defaults: Mapping[str, Any]

    def config(self, **options: Any) -> RewardModelConfig:
        """The config with ``options`` over this name's defaults."""
        unknown = sorted(set(options) - set(self.config_class.options()))
        if unknown:
            raise ValueError(f"reward model {self.name!r} takes no option {unknown}; its options are "
                             f"{list(self.config_class.options())}.")
        cfg = self.config_class(**{**self.defaults, **options})
        cfg.name = self.name
        return cfg


_REGISTRY: dict[str, RegisteredRewardModel] = {}
_builtins_loaded = False


def register_reward_model(name: str, *, description: str, **defaults: Any):
    """Class decorator: registers a :class:`RewardModelConfig` subclass as reward model ``name``.

    One config class may be registered under several names with different ``defaults`` (e.g. VLM-SD and its
    ablations). Registering a taken name is an error.

    Args:
        name: the name users pick it by (``reward.model=NAME``, ``--reward-model NAME``).

    Keyword Args:
        description: one line saying what it is (listed by the CLI).
        **defaults: option values this name sets.

    Examples:
        >>> @register_reward_model("always-one", description="pays 1")  # doctest: +SKIP
        ... @dataclass(kw_only=True)
        ... class AlwaysOneConfig(RewardModelConfig):
        ...     text, demos, needs_backend = "task", "none", False
        ...     def build(self, *, backend, instruction, demo=None, demos=None):
        ...         return AlwaysOne()
    """
    def register(cls: type[RewardModelConfig]) -> type[RewardModelConfig]:
        if not (isinstance(cls, type) and issubclass(cls, RewardModelConfig)):
            raise TypeError(f"register_reward_model({name!r}) decorates a RewardModelConfig subclass, not {cls!r}.")
        if name in _REGISTRY and _REGISTRY[name].config_class is not cls:
            raise ValueError(f"a reward model named {name!r} is already registered "
                             f"({_REGISTRY[name].config_class.__qualname__}); pick another name.")
        unknown = sorted(set(defaults) - set(cls.options()))
        if unknown:
            raise ValueError(f"register_reward_model({name!r}): {cls.__qualname__} has no option {unknown}.")
        _REGISTRY[name] = RegisteredRewardModel(name, description, cls, dict(defaults))
        return cls

    return register


def _registry() -> dict[str, RegisteredRewardModel]:
    global _builtins_loaded
    if not _builtins_loaded:
        _builtins_loaded = True
        for module in BUILTIN_MODULES:
            importlib.import_module(module)
    return _REGISTRY


def reward_model_names() -> tuple[str, ...]:
    """The registered reward models' names, in registration order (the package's first)."""
    return tuple(_registry())


def get_reward_model(name: str) -> RegisteredRewardModel:
    """The registry entry of ``name``; a ``ValueError`` listing the registered names for an unknown one."""
    registry = _registry()
    if name not in registry:
        raise ValueError(f"unknown reward model {name!r}; use one of {sorted(registry)} (registered with "
                         "torchrl_d2r.critics.registry.register_reward_model).")
    return registry[name]


def reward_model_config(name: str, **options: Any) -> RewardModelConfig:
    """The config of reward model ``name`` with ``options`` (see :meth:`RegisteredRewardModel.config`)."""
    return get_reward_model(name).config(**options)


class _Descriptions(Mapping):
    """name -> description, read live from the registry (so a newly registered model is listed)."""

    def __getitem__(self, name: str) -> str:
        return _registry()[name].description

    def __iter__(self) -> Iterator[str]:
        return iter(_registry())

    def __len__(self) -> int:
        return len(_registry())

    def __repr__(self) -> str:
        return repr(dict(self))


#: name -> what it is (the paper's baselines and ablations, and any model registered since).
REWARD_MODELS: Mapping[str, str] = _Descriptions()


def make_reward_model(name: str, backend: VLMBackend | None, *, instruction: str | None = None,
                      demo: np.ndarray | None = None, real_robot: bool = False, threshold: float | None = None,
                      seed: int = 0, s3d_files: tuple[str, str] | None = None,
                      calibration_demos: list[np.ndarray] | None = None) -> RewardModel:
    """A reward model of :data:`REWARD_MODELS` on ``backend``, from the options any model may take (each model
    reads those of its config: :meth:`RewardModelConfig.options`).

    Args:
        name: its name.
        backend: the VLM (for ``roboreward*``: ``teetone/RoboReward-8B`` in process).

    Keyword Args:
        instruction: the instruction / task description (``"preset:NAME"``: one of the paper's,
            :func:`~torchrl_d2r.critics.presets.resolve_instruction`).
        demo: the in-context demonstration's frames (``icl``, ``gvl``; RoboCLIP's target video).
        real_robot: the VLM-SD prompts' robot wording.
        threshold: the decision threshold (default: the model's own).
        seed: GVL's shuffles.
        s3d_files: RoboCLIP's ``(s3d_howto100m.pth, s3d_dict.npy)`` local paths.
        calibration_demos: RoboCLIP's normalization demos (default: ``[demo]``).
    """

    entry = get_reward_model(name)
    offered = {"real_robot": real_robot, "threshold": threshold, "seed": seed}
    if s3d_files is not None:
        offered.update(s3d_weights=s3d_files[0], s3d_dict=s3d_files[1])
    accepted = set(entry.config_class.options())
    cfg = entry.config(**{k: v for k, v in offered.items() if k in accepted})
    return cfg.build(backend=backend, instruction=resolve_instruction(instruction), demo=demo,
                     demos=calibration_demos)
