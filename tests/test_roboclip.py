"""RoboCLIP on the project's S3D-G, loading checkpoints in the original HowTo100M files' format (random weights)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_d2r.critics.roboclip import RoboCLIPRewardModel
from torchrl_d2r.critics.s3d import S3D, load_s3d

WORDS = np.array(["close", "the", "box", "open", "door", "push", "mug"])


@pytest.fixture(scope="module")
def s3d_files(tmp_path_factory):
    """s3d_howto100m.pth / s3d_dict.npy written in the original files' format, with random weights."""
    torch.manual_seed(0)
    model = S3D(WORDS)
    state = model.state_dict()
    for k in state:  # non-trivial batch-norm statistics, as a trained checkpoint has
        if k.endswith("running_mean"):
            state[k] = 0.1 * torch.randn_like(state[k])
        if k.endswith("running_var"):
            state[k] = 0.5 + torch.rand_like(state[k])
    folder = tmp_path_factory.mktemp("s3d")
    torch.save(state, folder / "s3d_howto100m.pth")
    np.save(folder / "s3d_dict.npy", WORDS)
    return folder / "s3d_howto100m.pth", folder / "s3d_dict.npy", state


def test_checkpoint_format_is_the_original_s3d_howto100m(s3d_files):
    *_, state = s3d_files
    shapes = {k: tuple(v.shape) for k, v in state.items()}
    assert len(shapes) == 537  # parameters and buffers of the HowTo100M checkpoint
    assert shapes["conv1.conv1.weight"] == (64, 24, 2, 4, 4)  # the space-to-depth stem
    assert shapes["conv_2c.conv2.weight"] == (192, 192, 3, 1, 1)  # separable: temporal part
    assert shapes["gating.fc.weight"] == (192, 192)
    assert shapes["mixed_4b.conv_b1_b.conv1.weight"] == (208, 96, 1, 3, 3)
    assert shapes["mixed_5c.gating_b3.fc.bias"] == (128,)
    assert shapes["fc.weight"] == (512, 1024)
    assert shapes["text_module.word_embd.weight"] == (66250, 300)
    assert shapes["text_module.fc1.weight"] == (2048, 300) and shapes["text_module.fc2.weight"] == (512, 2048)
    assert "mixed_3b.conv_b0.bn1.num_batches_tracked" in shapes


def test_load_s3d_reads_the_files_and_rejects_other_ones(s3d_files, tmp_path):
    weights, words, state = s3d_files
    model = load_s3d(weights, words)
    assert not model.training
    torch.testing.assert_close(model.state_dict()["mixed_4c.conv_b2_b.bn2.running_var"],
                               state["mixed_4c.conv_b2_b.bn2.running_var"])
    assert model.text_module.vocab["close"] == 1  # ids start at 1 (0 pads), in the word list's order
    bad = tmp_path / "other.pth"
    torch.save({"conv1.weight": torch.zeros(1)}, bad)
    with pytest.raises(ValueError, match="not an S3D HowTo100M state dict"):
        load_s3d(bad, words)
    with pytest.raises(ValueError, match="s3d_howto100m.pth and s3d_dict.npy"):
        load_s3d(tmp_path / "missing.pth", words)


def test_space_to_depth_stacks_each_2x2x2_neighbourhood():
    x = torch.arange(1 * 2 * 4 * 4 * 4, dtype=torch.float32).reshape(1, 2, 4, 4, 4)
    y = S3D.space_to_depth(x)
    assert y.shape == (1, 16, 2, 2, 2)
    # channel index = ((dt * 2 + dh) * 2 + dw) * C + c
    for dt in range(2):
        for dh in range(2):
            for dw in range(2):
                for c in range(2):
                    ch = ((dt * 2 + dh) * 2 + dw) * 2 + c
                    torch.testing.assert_close(y[0, ch], x[0, c, dt::2, dh::2, dw::2])


def test_text_tower_tokenizes_like_the_original():
    model = S3D(WORDS)
    ids = model.text_module.token_ids(["Close the BOX!", "unknown words only", "push " * 20])
    assert ids[0].tolist()[:4] == [1, 2, 3, 0] and ids[1].sum() == 0 and len(ids[2]) == 16 and (ids[2] == 6).all()


def _demo(n, seed, size=64):
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (1, size, size, 3))
    drift = np.linspace(0, 120, n)[:, None, None, None]
    return np.clip(base + drift, 0, 255).astype(np.uint8)


def test_roboclip_reward_is_the_percentile_normalized_similarity(s3d_files):
    weights, words, _ = s3d_files
    demos = [_demo(20, s) for s in range(3)]
    model = RoboCLIPRewardModel.from_files(weights, words, target_video=demos[0], num_frames=8, size=64)
    with pytest.raises(ValueError, match="calibrate"):
        model([demos[1]])
    low, high = model.calibrate(demos)
    windows = [d[s:s + 8] for d in demos for s in range(13)]
    sims = model.similarity(windows, subsample=False).numpy()
    assert (low, high) == pytest.approx(tuple(np.percentile(sims, [5, 95])))
    out = model(windows, subsample=False)
    expected = np.clip((sims - low) / (high - low), 0, 1)
    np.testing.assert_allclose(out.reward.numpy(), expected, rtol=1e-5, atol=1e-6)
    assert out.p_success.tolist() == pytest.approx(out.reward.tolist())
    # the ranking of the raw similarities is kept
    order = np.argsort(sims)
    assert (np.diff(out.reward.numpy()[order]) >= -1e-7).all()
    assert out.decision.tolist() == (out.reward > 0.5).tolist() and not model.binary
    # an episode is subsampled to num_frames frames, the last kept
    episode = _demo(31, 7)
    torch.testing.assert_close(model.similarity([episode]), model.similarity([episode[[0, 4, 9, 13, 17, 21, 26, 30]]],
                                                                             subsample=False))
    assert model.num_frames is None  # its frames are its own: an env renders every critic frame


def test_text_target_and_bad_arguments(s3d_files):
    weights, words, _ = s3d_files
    model = RoboCLIPRewardModel.from_files(weights, words, target_text="close the box", num_frames=8, size=64)
    text = load_s3d(weights, words).embed_text(["close the box"])[0]
    torch.testing.assert_close(model.target, text)
    with pytest.raises(ValueError, match="exactly one"):
        RoboCLIPRewardModel(load_s3d(weights, words))
    with pytest.raises(ValueError, match="uint8"):
        model.similarity([np.zeros((4, 8, 8, 3), np.float32)])


@pytest.mark.slow
def test_roboclip_from_the_registry_in_the_reward_transform(s3d_files):
    from torchrl.envs import TransformedEnv

    from torchrl_d2r.critics.registry import make_reward_model
    from torchrl_d2r.envs import make_env
    from torchrl_d2r.transforms import VLMRewardTransform

    weights, words, _ = s3d_files
    demos = [_demo(12, s, size=32) for s in range(2)]
    model = make_reward_model("roboclip", None, demo=demos[0], s3d_files=(weights, words), calibration_demos=demos)
    model.video_frames, model.size = 8, 32  # small for the test (the model is fully convolutional)
    model.calibrate(demos)
    env = TransformedEnv(make_env("metaworld/coffee-push", critic_pixels=True, critic_size=32, max_steps=6, seed=0),
                         VLMRewardTransform(model))
    td = env.rollout(6)
    r = td["next", "reward"].squeeze(-1)
    assert (r[:-1] == 0).all() and 0.0 <= r[-1].item() <= 1.0
    assert "backend_calls" not in env.transform.stats()  # no VLM backend behind RoboCLIP
    env.close()
