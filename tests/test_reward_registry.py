"""The reward-model registry (issue 18 §1): a model registered in one place is buildable by name, listed by the
CLI, and usable as the recipes' ``vlm`` reward source; unknown names are refused with the registered ones."""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest
import torch

from torchrl_d2r.critics import registry
from torchrl_d2r.critics.base import CriticOutput, RewardModel
from torchrl_d2r.critics.registry import (REWARD_MODELS, RewardModelConfig, get_reward_model, make_reward_model,
                                          register_reward_model, reward_model_config, reward_model_names)
from torchrl_d2r.vlm.base import ScoreResult


class LastFrameBrightness(RewardModel):
    """A test double: pays the last frame's mean brightness in [0, 1]; reads ``num_frames`` frames."""

    binary = False

    def __init__(self, *, instruction: str, num_frames: int, scale: float) -> None:
        self.instruction, self.num_frames, self.scale = instruction, num_frames, scale
        self.name = "last-frame brightness"
        self.seen: list[int] = []  # clip lengths scored

    def __call__(self, clips, instruction=None, *, subsample=True) -> CriticOutput:
        self.seen += [len(c) for c in clips]
        p = [float(np.asarray(c)[-1].mean()) / 255.0 * self.scale for c in clips]
        out = self._output([ScoreResult(p1=v, format_ok=True) for v in p])
        out.reward = torch.tensor(p, dtype=torch.float32)
        return out


@pytest.fixture
def dummy_registered(monkeypatch):
    """Registers ``test-brightness`` (and ``test-brightness-demo``, which reads a demo) for one test only."""
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._registry()))

    @register_reward_model("test-brightness", description="test double: the last frame's brightness")
    @dataclass(kw_only=True)
    class BrightnessConfig(RewardModelConfig):
        text: ClassVar[str] = "task"
        demos: ClassVar[str] = "none"
        needs_backend: ClassVar[bool] = False
        num_frames: int = 2
        scale: float = 1.0

        def build(self, *, backend, instruction, demo=None, demos=None):
            return LastFrameBrightness(instruction=instruction, num_frames=self.num_frames, scale=self.scale)

    @register_reward_model("test-brightness-demo", description="test double that reads a demo")
    @dataclass(kw_only=True)
    class DemoBrightnessConfig(BrightnessConfig):
        demos: ClassVar[str] = "one"

        def build(self, *, backend, instruction, demo=None, demos=None):
            self._need_demo(demo)
            return super().build(backend=backend, instruction=instruction)

    return BrightnessConfig


def test_a_registered_model_is_buildable_by_name_with_its_options(dummy_registered):
    assert "test-brightness" in reward_model_names() and "test-brightness" in REWARD_MODELS
    cfg = reward_model_config("test-brightness", scale=0.5)
    assert isinstance(cfg, dummy_registered) and cfg.name == "test-brightness" and cfg.scale == 0.5
    assert cfg.reads == ("task",)
    model = cfg.build(backend=None, instruction="open the drawer")
    assert model.scale == 0.5 and model.instruction == "open the drawer"
    # the generic entry point reads only the options the model has (no seed, no real_robot here)
    model = make_reward_model("test-brightness", None, instruction="x", seed=3, real_robot=True)
    assert isinstance(model, LastFrameBrightness)
    with pytest.raises(ValueError, match=r"takes no option \['sacle'\]; its options are \['threshold', "):
        reward_model_config("test-brightness", sacle=2.0)


def test_a_registered_model_is_a_cli_choice(dummy_registered):
    from torchrl_d2r.cli import build_parser

    parser = build_parser()
    evaluate = next(a for a in parser._subparsers._group_actions if isinstance(a, argparse._SubParsersAction))
    action = next(a for a in evaluate.choices["evaluate"]._actions if a.dest == "reward_model")
    assert "test-brightness" in action.choices and set(action.choices) == set(reward_model_names())
    args = parser.parse_args(["evaluate", "--demos", "d", "--critic", "c", "--reward-model", "test-brightness"])
    assert args.reward_model == ["test-brightness"]
    with pytest.raises(SystemExit):
        parser.parse_args(["evaluate", "--demos", "d", "--critic", "c", "--reward-model", "no-such-model"])


def test_a_registered_model_pays_the_reward_env(dummy_registered):
    from torchrl_d2r.frame_indices import subsample_indices
    from torchrl_d2r.rl.reward_sources import make_reward_env, reward_monitor

    steps = 5
    env = make_reward_env("metaworld/drawer-open", {"source": "vlm", "model": "test-brightness", "scale": 0.5},
                          max_steps=steps, seed=0)
    model = env.transform[0].critic
    assert isinstance(model, LastFrameBrightness) and model.scale == 0.5
    assert model.instruction == env.base_env.instruction  # it reads the task text
    # the reward env computed the frames the model reads, and the env renders only those
    assert env.base_env._critic_steps == frozenset(subsample_indices(steps + 1, 2))
    td = env.rollout(steps, break_when_any_done=False)
    reward = td["next", "reward"].reshape(-1)
    assert reward[:-1].eq(0).all() and 0 < reward[-1].item() <= 0.5
    frames = td["next", "critic_pixels"][-1]  # the last frame, as the model saw it
    assert math.isclose(reward[-1].item(), float(frames.float().mean()) / 255 * 0.5, rel_tol=1e-5)
    assert model.seen == [steps + 1] and reward_monitor(env).rates()["episodes"] == 1
    env.close()


def test_what_a_model_reads_is_asked_for(dummy_registered):
    from torchrl_d2r.rl.reward_sources import make_reward_env

    with pytest.raises(ValueError, match="test-brightness-demo needs the demos"):
        make_reward_env("metaworld/drawer-open", {"source": "vlm", "model": "test-brightness-demo"}, max_steps=3)
    with pytest.raises(ValueError, match="model=vlm-sd needs reward.critic"):
        make_reward_env("metaworld/drawer-open", {"source": "vlm"}, max_steps=3)


def test_unknown_names_list_the_registered_ones(dummy_registered):
    from torchrl_d2r.rl.reward_sources import make_reward_env

    for call in (lambda: get_reward_model("clip-score"), lambda: make_reward_model("clip-score", None),
                 lambda: make_reward_env("metaworld/drawer-open", {"source": "vlm", "model": "clip-score"})):
        with pytest.raises(ValueError, match="unknown reward model 'clip-score'") as err:
            call()
        assert all(name in str(err.value) for name in reward_model_names())
    with pytest.raises(ValueError, match="unknown reward source 'vlm-sd'; use one of"):
        make_reward_env("metaworld/drawer-open", {"source": "vlm-sd"})


def test_a_taken_name_is_refused(dummy_registered):
    with pytest.raises(ValueError, match="'vlm-sd' is already registered"):
        @register_reward_model("vlm-sd", description="a second VLM-SD")
        @dataclass(kw_only=True)
        class Other(RewardModelConfig):
            text, demos, needs_backend = "task", "none", True

            def build(self, *, backend, instruction, demo=None, demos=None):
                raise AssertionError


def test_a_config_that_does_not_say_what_it_reads_is_refused_when_defined():
    """The contract is checked when the class is defined, not left to base-class defaults: each of ``text``,
    ``demos`` and ``needs_backend`` declared (a subclass inherits its parent's), with an allowed value."""
    with pytest.raises(TypeError, match="NoDemos: .*'demos' to one of"):
        class NoDemos(RewardModelConfig):
            text, needs_backend = "task", True

    with pytest.raises(TypeError, match=r"Wrong.text = 'video': use one of \('instruction', 'task'\)"):
        class Wrong(RewardModelConfig):
            text, demos, needs_backend = "video", "none", True

    with pytest.raises(TypeError, match="needs_backend = 1"):
        class NotABool(RewardModelConfig):
            text, demos, needs_backend = "task", "none", 1

    class Base(RewardModelConfig):
        text, demos, needs_backend = "instruction", "one", False

    class Child(Base):  # inherits all three
        pass

    assert (Child.text, Child.demos, Child.needs_backend) == ("instruction", "one", False)


def test_repr_of_every_registered_model_and_its_transform(dummy_registered, tiny_vlm):
    from torchrl_d2r.testing.doubles import LastFrameBrightnessBackend

    from torchrl_d2r.critics.roboclip import RoboCLIPRewardModel
    from torchrl_d2r.critics.s3d import S3D
    from torchrl_d2r.transforms import VLMRewardTransform

    demo = np.random.default_rng(0).integers(0, 255, (12, 16, 16, 3), dtype=np.uint8)
    for name in reward_model_names():
        if name == "roboclip":  # its registered build reads S3D checkpoint files: random weights, a text target
            torch.manual_seed(0)
            model = RoboCLIPRewardModel(S3D(np.array(["open", "the", "drawer"])), target_text="open the drawer",
                                        num_frames=8, size=32)
        else:
            cfg = reward_model_config(name)
            # TOPReward reads log-likelihoods in process: the tiny Qwen3-VL
            backend = (tiny_vlm if name == "topreward" else LastFrameBrightnessBackend()) if cfg.needs_backend else None
            model = cfg.build(backend=backend, instruction="open the drawer", demo=demo, demos=[demo])
        assert repr(model)
        text = repr(VLMRewardTransform(model))
        assert text.startswith("VLMRewardTransform(") and type(model).__name__ in text, text


def test_every_registered_config_says_what_it_reads():
    for name in reward_model_names():
        cfg = reward_model_config(name)
        assert repr(cfg).startswith(type(cfg).__name__ + f"(name={name!r}"), repr(cfg)
        assert cfg.reads[0] in ("instruction", "task")
        assert ("backend" in cfg.reads) == cfg.needs_backend
    # the paper's VLM-SD reads the optimizable instruction; its baselines the task description
    assert reward_model_config("vlm-sd").text == "instruction" and reward_model_config("gvl").text == "task"
    assert reward_model_config("roboclip").reads == ("task", "demo", "demos")


def test_the_reward_source_config_reads_a_recipe_mapping(dummy_registered):
    from omegaconf import OmegaConf

    from torchrl_d2r.rl.reward_sources import RewardSourceConfig

    recipe = OmegaConf.create({"source": "vlm", "mode": "episode_end", "model": "test-brightness", "critic": None,
                               "fp_rate": 1.0, "s3d_weights": None, "demo_index": 0, "scale": 0.25})
    cfg = RewardSourceConfig.of(recipe)
    # None takes the default; a registered model's option goes to options
    assert cfg.critic is None and cfg.options == {"scale": 0.25} and cfg.model == "test-brightness"
    assert RewardSourceConfig.of(cfg) is cfg
    with pytest.raises(ValueError, match=r"reward.treshold is not a reward setting: use one of \["):
        RewardSourceConfig.of({"source": "vlm", "treshold": 0.7})
    with pytest.raises(ValueError, match="reward.mode must be one of"):
        RewardSourceConfig(source="gt", mode="sometimes")


def test_a_typed_reward_source_builds_the_same_env_as_its_mapping(dummy_registered):
    from torchrl_d2r.rl.reward_sources import RewardSourceConfig, make_reward_env

    typed = RewardSourceConfig(source="vlm", model="test-brightness", options={"scale": 0.25})
    rewards = []
    for reward in (typed, {"source": "vlm", "model": "test-brightness", "scale": 0.25}):
        env = make_reward_env("metaworld/drawer-open", reward, max_steps=3, seed=1)
        torch.manual_seed(0)
        rewards.append(env.rollout(3, break_when_any_done=False)["next", "reward"])
        assert env.transform[0].critic.scale == 0.25
        env.close()
    torch.testing.assert_close(*rewards)


def test_one_reward_config_with_one_answer_rule_default():
    """The recipes' ``reward`` schema is the library's RewardSourceConfig itself; the answer rule's default is one
    constant, read by the reward config, the LeRobot plugin's config, the AnswerRule and the CLI's flag; a model's
    own option reaches its config through ``reward.options`` of a composed recipe config."""
    import sys
    from dataclasses import fields
    from pathlib import Path

    from omegaconf import OmegaConf

    from torchrl_d2r.cli import build_parser
    from torchrl_d2r.lerobot_plugin import Demo2RewardConfig
    from torchrl_d2r.rl.reward_sources import RewardSourceConfig
    from torchrl_d2r.vlm import ANSWER_RULES, AnswerRule
    from torchrl_d2r.vlm.base import DEFAULT_ANSWER_RULE

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from recipes.common import schema

    assert schema.RewardConfig is RewardSourceConfig
    assert OmegaConf.get_type(OmegaConf.structured(schema.RecipeConfig), "reward") is RewardSourceConfig
    defaults = {f.name: f.default for f in fields(RewardSourceConfig)}
    assert defaults["answer_rule"] == DEFAULT_ANSWER_RULE == AnswerRule().mode == ANSWER_RULES[0]
    assert {f.name: f.default for f in fields(Demo2RewardConfig)}["answer_rule"] == DEFAULT_ANSWER_RULE
    for command in ("evaluate", "optimize"):
        sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
        flag = next(a for a in sub._actions if "--answer-rule" in a.option_strings)
        assert flag.default == DEFAULT_ANSWER_RULE and tuple(flag.choices) == ANSWER_RULES
    with pytest.raises(ValueError, match="reward.answer_rule must be one of"):
        RewardSourceConfig(answer_rule="lenient")
    composed = OmegaConf.merge(OmegaConf.structured(schema.RecipeConfig),
                               OmegaConf.from_dotlist(["reward.source=vlm", "reward.options.threshold=0.3"]))
    assert RewardSourceConfig.of(composed.reward).options == {"threshold": 0.3}
