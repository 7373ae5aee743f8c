"""The VLM reward on any TorchRL env that renders: a gymnasium MuJoCo env in ``GymEnv``, not one of ours.

The recipe of docs/critic.md ("Any TorchRL env"), run as written: ``GymEnv(..., from_pixels=True)`` (or torchrl's
``PixelRenderTransform``), a fixed horizon with ``StepCounter(max_steps)``, the critic reading ``"pixels"``, an
instruction written by hand. Pusher-v5 renders headless here (EGL) and never terminates early.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.envs import Compose, GymEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_d2r.critics import VLMSuccessDetector, resize_frames
from torchrl_d2r.testing import LastFrameBrightnessBackend
from torchrl_d2r.transforms import VLMRewardTransform

T = 6
SIZE = 64
INSTRUCTION = ("The robot arm must push the white object onto the red target on the table. Output 1 if, in the "
               "final frame, the object rests on the red target; otherwise output 0.")


def make_gym_reward_env(critic, *, render_transform: bool = False, max_steps: int = T) -> TransformedEnv:
    """The recipe: a gymnasium env with pixels, a fixed horizon, and the VLM reward at each episode's end."""
    if render_transform:  # the env's observations stay as they are; torchrl renders into "pixels"
        from torchrl.record import PixelRenderTransform

        base = GymEnv("Pusher-v5", render_mode="rgb_array", width=SIZE, height=SIZE)
        render = [PixelRenderTransform(out_keys=["pixels"],
                                       preproc=lambda x: torch.from_numpy(np.ascontiguousarray(x)))]
    else:
        base = GymEnv("Pusher-v5", from_pixels=True, pixels_only=False, width=SIZE, height=SIZE)
        render = []
    return TransformedEnv(base, Compose(
        *render,
        StepCounter(max_steps=max_steps),  # sets truncated (so done) at max_steps: the episode end the critic scores
        VLMRewardTransform(critic, in_keys=["pixels"], instruction=INSTRUCTION),
    ))


@pytest.mark.parametrize("render_transform", [False, True], ids=["from_pixels", "PixelRenderTransform"])
def test_gym_env_recipe_rewards_each_episode_end(render_transform):
    backend = LastFrameBrightnessBackend()
    env = make_gym_reward_env(VLMSuccessDetector(backend, image_size=32), render_transform=render_transform)
    check_env_specs(env)
    backend.queries.clear()
    td = env.rollout(2 * T, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    # a fixed horizon: episodes end at exactly max_steps, never earlier, and only by truncation
    assert done.nonzero().squeeze(-1).tolist() == [T - 1, 2 * T - 1]
    assert not td["next", "terminated"].any()
    scored = td["next", "vlm_scored"].squeeze(-1)
    assert torch.equal(scored, done)  # one critic call per episode, at its end
    reward = td["next", "reward"].squeeze(-1)
    assert (reward[~done] == 0).all()
    assert len(backend.queries) == 2
    for q, end in zip(backend.queries, (T - 1, 2 * T - 1)):
        # the critic saw the episode's own rendered pixels: its last frame is the final observation, resized
        last = td["next", "pixels"][end].numpy()
        assert np.array_equal(np.asarray(q.images[-1]), resize_frames(last[None], 32)[0])
        assert len(q.images) == 5 and f"Instruction: {INSTRUCTION}\n" in q.content[-1]
    # its decision is the reward (the double says 1 for a frame brighter than half)
    p = td["next", "vlm_p_success"].squeeze(-1)[done]
    assert torch.equal(reward[done], (p > 0.5).float())
    env.close()


def test_gym_env_recipe_with_the_tiny_qwen3_vl(tiny_vlm_path):
    """The same recipe on the real Qwen3-VL architecture (random weights: the decision means nothing). Run in a
    fresh interpreter, as the RLPD-on-a-gym-env test below and for its reason: in a 2-worker run gymnasium's
    offscreen viewer once returned black frames here too (the transform refused them), never alone."""
    import subprocess
    import sys

    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import test_any_env as t; "
            f"t._gym_env_recipe_with_the_tiny_qwen3_vl({str(tiny_vlm_path)!r})")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]


def _gym_env_recipe_with_the_tiny_qwen3_vl(tiny_vlm_path: str) -> None:
    from torchrl_d2r.vlm import TransformersVLM

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tiny_vlm = TransformersVLM(tiny_vlm_path, device="cpu")
        env = make_gym_reward_env(VLMSuccessDetector(tiny_vlm), max_steps=4)
        td = env.rollout(4, break_when_any_done=False)
    assert td["next", "vlm_scored"].squeeze(-1).tolist() == [False, False, False, True]
    assert td["next", "reward"][-1].item() in (0.0, 1.0)
    assert 0.0 <= td["next", "vlm_p_success"][-1].item() <= 1.0
    env.close()


def _record_pusher_demos(root, episodes: int = 2, steps: int = 8):
    """Demonstrations of Pusher-v5 as a LeRobot recording would hold them (state, action, a camera; no
    labels), written by lerobot's own writer. Random actions: a stand-in for teleoperated demos."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    env = GymEnv("Pusher-v5", from_pixels=True, pixels_only=False, width=SIZE, height=SIZE)
    feats = {"observation.state": {"dtype": "float32", "shape": (23,), "names": None},
             "action": {"dtype": "float32", "shape": (7,), "names": None},
             "observation.images.top": {"dtype": "video", "shape": (SIZE, SIZE, 3),
                                        "names": ["height", "width", "channels"]}}
    ds = LeRobotDataset.create("me/pusher", fps=20, features=feats, root=root, use_videos=True)
    for e in range(episodes):
        td = env.rollout(steps, break_when_any_done=False)
        for t in range(steps):
            ds.add_frame({"observation.state": td["observation"][t].float().numpy(),
                          "action": td["action"][t].float().numpy(),
                          "observation.images.top": td["pixels"][t].numpy(), "task": "push the object"})
        ds.save_episode(parallel_encoding=False)
    ds.finalize()
    env.close()
    return root


@pytest.mark.slow
def test_rlpd_on_a_gym_env_with_demos_recorded_elsewhere(tmp_path):
    """Run in a fresh interpreter: gymnasium's own offscreen viewer shares the process's EGL state with every
    renderer earlier tests left in it, and in a 2-worker run (pytest-xdist) its frames came back black twice (never
    alone, nor with its file); a process of its own makes the test about the recipe, not about that state."""
    import subprocess
    import sys

    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import test_any_env as t; "
            f"from pathlib import Path; t._rlpd_on_a_gym_env_with_demos_recorded_elsewhere(Path({str(tmp_path)!r}))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]


def _rlpd_on_a_gym_env_with_demos_recorded_elsewhere(tmp_path):
    """docs/real-robot.md's "RLPD on your own env": demos from a LeRobot recording (a label rule, no next.reward)
    as the offline half, the gym env with the critic's episode-end reward as the online half, RLPDLoss updates."""
    from torchrl.collectors import Collector
    from torchrl.data import OfflineToOnlineReplayBuffer, ReplayBuffer, TensorStorage
    from torchrl.envs import DoubleToFloat
    from torchrl.objectives import SoftUpdate

    from torchrl_d2r.data import read_demo_transitions
    from torchrl_d2r.objectives import RLPDLoss, make_ensemble_qvalue, make_tanh_normal_actor

    torch.manual_seed(0)
    path = _record_pusher_demos(tmp_path / "pusher")
    keys = ["observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
            ("next", "terminated")]
    critic = VLMSuccessDetector(LastFrameBrightnessBackend(), image_size=32)
    env = TransformedEnv(GymEnv("Pusher-v5", from_pixels=True, pixels_only=False, width=SIZE, height=SIZE),
                         Compose(DoubleToFloat(), StepCounter(max_steps=T),
                                 VLMRewardTransform(critic, in_keys=["pixels"], instruction=INSTRUCTION)))
    demos = read_demo_transitions(path, success_last_k=2, progress=False)
    assert demos["next", "reward"].sum() == 2  # 1 at each demo's last step
    offline = ReplayBuffer(storage=TensorStorage(demos.select(*keys)))   # the demos are the storage
    rb = OfflineToOnlineReplayBuffer(offline, online_capacity=1000, offline_fraction=0.5, batch_size=16)
    obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    actor = make_tanh_normal_actor(obs_dim, env.action_spec, hidden=(32, 32))
    qnet = make_ensemble_qvalue(obs_dim, act_dim, num_heads=4, hidden=(32, 32))
    loss = RLPDLoss(actor, qnet, action_spec=env.action_spec, num_min_qvalue_nets=2)
    loss.make_value_estimator(gamma=0.99)
    target = SoftUpdate(loss, tau=0.005)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
    collector = Collector(env, actor, frames_per_batch=T, total_frames=2 * T, auto_register_policy_transforms=False)
    before = [p.detach().clone() for p in actor.parameters()]
    for batch in collector:
        batch = batch.reshape(-1)
        assert batch["next", "vlm_scored"].sum() == 1  # one critic call per collected episode, at its end
        rb.extend(batch.select(*keys))
        for _ in range(2):
            sample = rb.sample()
            assert sample.shape == (16,)
            out = loss(sample)
            optim.zero_grad()
            (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
            optim.step()
            target.step()
    collector.shutdown()
    assert any(not torch.equal(a, b) for a, b in zip(before, actor.parameters()))
