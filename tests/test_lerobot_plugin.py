"""Demo2Reward inside LeRobot (issue 40): LeRobot's own factory builds the "demo2reward" reward model, and its
compute_reward on a LeRobot-style batch gives the decisions VLMSuccessDetector gives on the same clips."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch


def test_lerobots_factory_builds_the_critic_and_it_decides_as_ours(tiny_vlm_path, tmp_path):
    import torchrl_d2r.lerobot_plugin  # noqa: F401  (registers "demo2reward")
    from lerobot.rewards import make_reward_model, make_reward_model_config

    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.testing import progress_demos
    from torchrl_d2r.vlm import TransformersVLM

    run = tmp_path / "run"
    run.mkdir()
    (run / "best.json").write_text(json.dumps({"instruction": "Is the frame bright in the last frame?"}))
    cfg = make_reward_model_config("demo2reward", critic=str(tiny_vlm_path), instruction=f"run:{run}",
                                   image_key="observation.images.cam", device="cpu", output="probability")
    model = make_reward_model(cfg)
    assert type(model).__name__ == "Demo2RewardRewardModel" and cfg.type == "demo2reward"
    clips = [d.images["cam"][:12] for d in progress_demos(3, T=12, size=32)]  # uint8 [T, H, W, 3]
    batch = {"observation.images.cam": torch.from_numpy(np.stack(clips)).permute(0, 1, 4, 2, 3).float() / 255}
    p = model.compute_reward(batch)
    ours = VLMSuccessDetector(TransformersVLM(tiny_vlm_path, device="cpu"),
                              instruction="Is the frame bright in the last frame?")(clips)
    assert p.shape == (3,) and torch.allclose(p, ours.p_success.float(), atol=1e-5)
    model.config.output = "decision"
    assert model.compute_reward(batch).tolist() == ours.decision.float().tolist()
    # lerobot 0.7's name (its reward classifier's contract): 0/1 at config.threshold, or at the one given
    assert model.predict_reward(batch).tolist() == ours.decision.float().tolist()
    mid = float(ours.p_success.median())
    assert model.predict_reward(batch, threshold=mid).tolist() == (ours.p_success > mid).float().tolist()


def test_bad_batches_and_configs_are_named():
    from torchrl_d2r.lerobot_plugin import Demo2RewardConfig
    from torchrl_d2r.lerobot_plugin.modeling_demo2reward import clips_from_batch

    with pytest.raises(ValueError, match="give instruction"):
        Demo2RewardConfig(device="cpu")
    with pytest.raises(ValueError, match="'decision' or 'probability'"):
        Demo2RewardConfig(device="cpu", instruction="x", output="logits")
    with pytest.raises(ValueError, match=r"\[B, T, 3, H, W\]"):
        clips_from_batch(torch.zeros(2, 3, 32, 32))
