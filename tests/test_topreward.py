"""LeRobot's TOPReward as a peer critic: the same numbers as LeRobot's own model, the frames it says, a threshold, an
env's reward, the CLI's table and the recipes' reward source — on the tiny random-weight Qwen3-VL (mechanics only)."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch

from torchrl_d2r.critics import subsample_indices
from torchrl_d2r.critics.registry import make_reward_model
from torchrl_d2r.critics.topreward import IMAGE_KEY, TOPRewardCritic

rng = np.random.default_rng(0)


def _clips(*lengths, size=32):
    return [rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8) for n in lengths]


@pytest.fixture(scope="module")
def critic(tiny_vlm):
    return make_reward_model("topreward", tiny_vlm, instruction="close the box")


@pytest.fixture(scope="module")
def lerobots_own(tiny_vlm_path):
    """LeRobot's TOPReward loaded by LeRobot itself (its factory, its pre-processor), on the same model folder."""
    from lerobot.rewards import make_reward_model as lerobot_make
    from lerobot.rewards import make_reward_model_config
    from lerobot.rewards.topreward.processor_topreward import make_topreward_pre_post_processors

    cfg = make_reward_model_config("topreward", vlm_name=str(tiny_vlm_path), torch_dtype="float32", device="cpu")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = lerobot_make(cfg)
    return model, make_topreward_pre_post_processors(cfg)[0]


def test_scores_are_lerobots_own_on_the_frames_it_says(critic, lerobots_own):
    model, preprocessor = lerobots_own
    clips = _clips(1, 5, 40)
    out = critic(clips)
    for clip, p in zip(clips, out.p_success):
        batch = critic.batch(clip)
        idx = list(subsample_indices(len(clip), 16))
        # the frames are D_sub's subsampling rule's, as [1, T, 3, H, W]
        assert torch.equal(batch[IMAGE_KEY], torch.from_numpy(clip[idx]).permute(0, 3, 1, 2).unsqueeze(0))
        assert batch["task"] == "close the box"
        with torch.no_grad():
            # log P("True"), LeRobot's number, by its own name: compute_log_probability from lerobot 0.7
            own_method = getattr(model, "compute_log_probability", None) or model.compute_reward
            own = own_method(preprocessor(batch)).item()
        assert p.item() == pytest.approx(float(np.exp(own)), rel=1e-5)
    assert bool(out.scored.all()) and not bool(out.malformed.any())
    assert out.results[0].answer.startswith("log P(True) ")
    # the VLM is shared with the backend, not loaded twice
    assert critic.lerobot_model.model is critic.backend.model


def test_threshold_decides_and_binary_pays_the_decision(tiny_vlm, critic):
    clips = _clips(3, 8)
    p = critic(clips).p_success
    assert "P(True) > 0.5" in critic.name
    low = make_reward_model("topreward", tiny_vlm, instruction="close the box", threshold=float(p.min()) / 2)
    out = low(clips)
    assert out.decision.all() and torch.allclose(out.reward, p)  # continuous by default: P("True")
    binary = TOPRewardCritic(tiny_vlm, instruction="close the box", threshold=float(p.min()) / 2, binary=True)
    assert binary(clips).reward.tolist() == [1.0, 1.0]
    assert not critic(clips).decision.any()  # a random model's P("True") is far below 0.5
    with pytest.raises(ValueError, match="num_frames must be >= 2"):
        TOPRewardCritic(tiny_vlm, instruction="x", num_frames=1)
    with pytest.raises(ValueError, match=r"threshold is a probability"):
        TOPRewardCritic(tiny_vlm, instruction="x", threshold=-3.0)


def test_refuses_a_backend_that_is_not_in_process():
    from torchrl_d2r.testing import LastFrameBrightnessBackend

    with pytest.raises(ValueError, match="runs on a VLM in this process"):
        make_reward_model("topreward", LastFrameBrightnessBackend(), instruction="x")


def test_the_reward_transform_pays_its_p_true_at_the_episode_end(critic):
    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from torchrl_d2r.envs import make_env
    from torchrl_d2r.transforms import VLMRewardTransform

    env = TransformedEnv(make_env("metaworld/box-close", critic_pixels=True, critic_size=32, max_steps=3, seed=0),
                         VLMRewardTransform(critic))
    check_env_specs(env)
    td = env.rollout(3)
    rewards = td["next", "reward"].squeeze(-1)
    assert rewards[:-1].tolist() == [0.0, 0.0]
    frames = torch.cat([td["critic_pixels"][:1], td["next", "critic_pixels"]]).numpy()  # the episode's 4 frames
    assert rewards[-1].item() == pytest.approx(critic([frames]).p_success.item(), rel=1e-5)
    env.close()


def test_recipe_reward_source_builds_it_with_its_options(tiny_vlm_path):
    from omegaconf import OmegaConf

    from torchrl_d2r.rl.reward_sources import make_reward_env

    reward = OmegaConf.create({"source": "vlm", "critic": str(tiny_vlm_path), "model": "topreward", "num_frames": 8})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = make_reward_env("metaworld/box-close", reward, max_steps=4)
    critic = env.transform[0].critic
    assert type(critic) is TOPRewardCritic and critic.num_frames == 8
    from torchrl_d2r.envs.tasks import get_task_info

    assert critic.instruction == get_task_info("metaworld/box-close").instruction  # the task description
    env.close()


@pytest.mark.slow
def test_evaluate_reward_model_cli_states_the_threshold(demo_dataset, tiny_vlm_path, tmp_path, capsys):
    from torchrl_d2r.cli import main

    out = tmp_path / "models.json"
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--num-demos", "1",
                 "--num-test", "0", "--clip-stride", "25", "--reward-model", "topreward", "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())["reports"]
    assert row["name"] == "TOPReward (LeRobot's; P(True) > 0.5, 16 frames)" and row["split"] == "optimize[::25]"
    assert row["confusion"]["positives"] + row["confusion"]["negatives"] == 4
    assert "TOPReward" in capsys.readouterr().out


def test_lerobots_log_likelihood_is_called_by_the_installed_versions_name():
    from torchrl_d2r.critics.topreward import lerobot_log_p_true

    class Old:
        def compute_reward(self, batch):
            return torch.tensor([-1.0])

    class New:
        def compute_log_probability(self, batch):
            return torch.tensor([-2.0])

    import lerobot
    from packaging.version import Version

    if Version(lerobot.__version__) >= Version("0.7.0"):
        assert lerobot_log_p_true(New(), {}).item() == -2.0
        with pytest.raises(AttributeError):
            lerobot_log_p_true(Old(), {})
    else:
        assert lerobot_log_p_true(Old(), {}).item() == -1.0
        with pytest.raises(AttributeError):
            lerobot_log_p_true(New(), {})
