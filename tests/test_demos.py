"""Demonstrations: ``d2r collect`` -> LeRobot v3 (lerobot's writer) -> lerobot's reader / TorchRL buffer."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import DEMO_SEED, DEMO_TASK

from torchrl_d2r.data import demo_features, load_demo_buffer, read_demo_episodes, write_lerobot_dataset
from torchrl_d2r.data.collect import rollout_scripted_episode
from torchrl_d2r.envs import make_env

T = 100


def _lerobot(path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/demos", root=path, return_uint8=True)


def test_collect_writes_a_lerobot_v3_dataset(demo_dataset):
    info = json.loads((demo_dataset / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["total_episodes"] == 3 and info["total_frames"] == 3 * T
    feats = info["features"]
    assert feats["observation.images.corner2"]["dtype"] == "video"
    assert feats["observation.images.corner2"]["shape"] == [224, 224, 3]
    assert feats["observation.images.corner2_84"]["shape"] == [84, 84, 3]
    for key in ("observation.state", "action", "next.success", "next.reward", "next.done"):
        assert key in feats
    side = json.loads((demo_dataset / "meta" / "d2r.json").read_text())
    assert side["task"] == DEMO_TASK and side["num_episodes"] == 3 and side["rejected"] == 0


@pytest.mark.slow
def test_lerobot_reads_back_the_same_labels_and_frames(demo_dataset):
    """Re-rolling the same seeded env gives the raw frames; lerobot's reader must give them back
    within video-codec error, and labels, states and actions exactly."""
    ds = _lerobot(demo_dataset)
    assert ds.meta.total_episodes == 3
    env = make_env(DEMO_TASK, critic_pixels=True, pixels=True, reward_mode="gt_sparse", seed=DEMO_SEED,
                   shadows=False)
    from metaworld.policies import ENV_POLICY_MAP

    policy = ENV_POLICY_MAP[env.scene]()
    hf = ds.hf_dataset.with_format("numpy")
    for e in range(3):
        raw = rollout_scripted_episode(env, policy)
        rows = np.flatnonzero(np.asarray(hf["episode_index"]) == e)
        assert len(rows) == T
        success = np.asarray(hf["next.success"])[rows].reshape(T)
        assert np.array_equal(success, raw["next.success"].reshape(T))
        assert not success[0] and success[-1], "labels are 0 at the start and 1 at the end"
        assert np.array_equal(np.asarray(hf["observation.state"])[rows], raw["observation.state"])
        assert np.array_equal(np.asarray(hf["action"])[rows], raw["action"])
        assert np.asarray(hf["next.reward"])[rows].reshape(T).tolist() == [0.0] * (T - 1) + [1.0]
        for t in (0, 37, T - 1):
            item = ds[int(rows[t])]
            assert item["task"] == "push a mug under a coffee machine"
            for key in ("observation.images.corner2", "observation.images.corner2_84"):
                decoded = item[key].permute(1, 2, 0).numpy().astype(np.float32)
                err = np.abs(decoded - raw[key][t].astype(np.float32)).mean()
                assert err < 6.0, f"{key} frame {t}: mean abs error {err:.2f} exceeds AV1 codec error"
    env.close()


def test_read_demo_episodes(demo_episodes):
    assert [d.episode_index for d in demo_episodes] == [0, 1, 2]
    for d in demo_episodes:
        assert len(d) == T and d.images["corner2"].shape == (T, 224, 224, 3)
        assert d.images["corner2_84"].shape == (T, 84, 84, 3)
        assert d.state.shape == (T, 39) and d.action.shape == (T, 4)
        assert not d.success[0] and d.success[-1]
        assert d.task == "push a mug under a coffee machine"


def test_demo_buffer_holds_ted_transitions(demo_dataset, demo_episodes):
    rb = load_demo_buffer(demo_dataset, batch_size=40, slice_len=10, critic_camera="corner2",
                          policy_camera="corner2_84", progress=False)
    assert len(rb) == 3 * T
    from torchrl.data.datasets import LeRobotExperienceReplay

    from torchrl_d2r.data.demo_replay_buffer import DemoReplayBuffer

    assert isinstance(rb, DemoReplayBuffer) and isinstance(rb, LeRobotExperienceReplay)
    torch.manual_seed(0)
    s = rb.sample()
    assert s["observation"].shape == (40, 39) and s["pixels"].shape == (40, 84, 84, 3)
    assert s["critic_pixels"].shape == (40, 224, 224, 3) and s["critic_pixels"].dtype == torch.uint8
    assert s["next", "reward"].shape == (40, 1)
    # slices never cross episodes and are consecutive frames
    ep, frame = s["episode"].view(4, 10), s["frame"].view(4, 10)
    assert (ep == ep[:, :1]).all() and (frame.diff(dim=1) == 1).all()
    for i in range(40):
        d = demo_episodes[int(s["episode"][i])]
        t = int(s["frame"][i])
        nxt = min(t + 1, T - 1)
        assert torch.equal(s["observation"][i], torch.from_numpy(d.state[t]))
        assert torch.equal(s["next", "observation"][i], torch.from_numpy(d.state[nxt]))
        assert torch.equal(s["critic_pixels"][i], torch.from_numpy(d.images["corner2"][t]))
        assert bool(s["next", "success"][i]) == bool(d.success[t])
        # SliceSampler marks slice ends done/truncated too (torchrl's convention); episode ends stay done
        assert bool(s["next", "done"][i]) == (t == T - 1 or i % 10 == 9)
    assert not s["next", "terminated"].any()
    full = rb[:]  # the storage itself: done exactly at the last step of each episode
    assert full["next", "done"].squeeze(-1).nonzero().squeeze(-1).tolist() == [T - 1, 2 * T - 1, 3 * T - 1]


def test_demo_buffer_serves_offline_to_online_mixing(demo_dataset):
    """The demo buffer is the offline half of torchrl's RLPD-style 50/50 buffer, next to online
    transitions from the real env."""
    from torchrl.data import OfflineToOnlineReplayBuffer
    from torchrl.envs import ExcludeTransform

    demos = load_demo_buffer(demo_dataset, progress=False,
                             transform=ExcludeTransform("episode", "frame", "language_instruction"))
    rb = OfflineToOnlineReplayBuffer(demos, online_capacity=100, offline_fraction=0.5)
    env = make_env(DEMO_TASK, reward_mode="gt_sparse", seed=0)
    online = env.rollout(20)
    env.close()
    rb.extend(online)
    assert len(demos) == 3 * T  # the demos were not modified
    batch = rb.sample(32)
    assert batch.batch_size == (32,)
    assert set(batch.keys(True, True)) == set(online.keys(True, True))
    from_online = (batch["observation"][:, None] == online["observation"][None]).all(-1).any(-1)
    assert from_online.tolist() == [False] * 16 + [True] * 16


# ---- bad input --------------------------------------------------------------------------------

def _tiny_dataset(path, *, features, episodes):
    return write_lerobot_dataset(path, episodes, features=features, fps=10, instruction="do it")


def test_dataset_without_success_labels_is_a_clear_error(tmp_path):
    feats = demo_features(3, 2, {"cam": 32})
    del feats["next.success"]
    ep = {"observation.state": np.zeros((4, 3), np.float32), "action": np.zeros((4, 2), np.float32),
          "next.reward": np.zeros((4, 1), np.float32), "next.done": np.zeros((4, 1), bool),
          "observation.images.cam": np.zeros((4, 32, 32, 3), np.uint8)}
    path = _tiny_dataset(tmp_path / "nolabels", features=feats, episodes=[ep])
    with pytest.raises(ValueError, match="no success labels: the feature 'next.success' is missing"):
        read_demo_episodes(path, progress=False)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    feats = demo_features(3, 2, {"cam": 32})
    ep = {"observation.state": np.zeros((4, 3), np.float32), "action": np.zeros((4, 2), np.float32),
          "next.reward": np.zeros((4, 1), np.float32), "next.done": np.zeros((4, 1), bool),
          "next.success": np.array([[0], [0], [1], [1]], bool),
          "observation.images.cam": np.full((4, 32, 32, 3), 100, np.uint8)}
    return _tiny_dataset(tmp_path_factory.mktemp("small") / "small", features=feats, episodes=[ep])


def test_missing_camera_is_a_clear_error(small_dataset):
    with pytest.raises(ValueError, match="missing camera feature 'observation.images.corner2'.*observation.images.cam"):
        read_demo_episodes(small_dataset, cameras=["corner2"], progress=False)


def test_wrong_image_shape_is_a_clear_error(small_dataset):
    with pytest.raises(ValueError, match=r"'observation.images.cam' has shape \(32, 32, 3\), expected \(224, 224, 3\)"):
        read_demo_episodes(small_dataset, cameras=["cam"], image_size=224, progress=False)


def test_empty_dataset_is_a_clear_error(tmp_path):
    path = _tiny_dataset(tmp_path / "empty", features=demo_features(3, 2, {}), episodes=[])
    with pytest.raises(ValueError, match="the dataset is empty"):
        read_demo_episodes(path, progress=False)


def test_not_a_dataset_folder_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="is empty"):
        read_demo_episodes(tmp_path, progress=False)
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(FileNotFoundError, match=r"holds no LeRobot dataset \(no meta/info.json\)"):
        read_demo_episodes(tmp_path, progress=False)


def test_episodes_with_ragged_columns_are_refused(tmp_path):
    feats = demo_features(3, 2, {})
    ep = {"observation.state": np.zeros((4, 3), np.float32), "action": np.zeros((3, 2), np.float32),
          "next.reward": np.zeros((4, 1), np.float32), "next.done": np.zeros((4, 1), bool),
          "next.success": np.zeros((4, 1), bool)}
    with pytest.raises(ValueError, match="columns of different lengths"):
        _tiny_dataset(tmp_path / "ragged", features=feats, episodes=[ep])


def test_collect_refuses_robosuite_and_counts_rejections(tmp_path):
    from torchrl_d2r.data import collect_scripted_demos

    with pytest.raises(ValueError, match="convert-robomimic"):
        collect_scripted_demos("robosuite/can", 1, tmp_path / "x")
    # 5-step episodes are too short to solve the task: every attempt is rejected, then a clear error
    with pytest.raises(RuntimeError, match=r"only 0 of 2 scripted episodes ended in success"):
        collect_scripted_demos(DEMO_TASK, 1, tmp_path / "y", max_steps=5, max_attempts=2, progress=False,
                               shadows=False)
    assert not (tmp_path / "y" / "meta" / "d2r.json").exists()


def test_keep_failures_writes_unsuccessful_episodes(tmp_path):
    from torchrl_d2r.data import collect_scripted_demos

    result = collect_scripted_demos(DEMO_TASK, 2, tmp_path / "z", max_steps=5, keep_failures=True, progress=False,
                                    shadows=False)
    assert (result.accepted, result.rejected) == (2, 0)
    eps = read_demo_episodes(result.path, cameras=[], progress=False)
    assert [len(e) for e in eps] == [5, 5] and not any(e.success.any() for e in eps)


def test_demo_actions_are_the_executed_ones(demo_dataset, demo_episodes):
    """The scripted policies emit actions outside [-1, 1] that MetaWorld clips: the dataset stores the
    clipped (executed) action, and re-executing the stored actions reproduces the stored states."""
    actions = torch.as_tensor(np.concatenate([ep.action for ep in demo_episodes]))
    assert actions.abs().max() <= 1.0 and (actions.abs() == 1.0).any()  # clipped, and clipping did happen
    first = demo_episodes[0]
    env = make_env(DEMO_TASK, seed=DEMO_SEED, max_steps=T)
    td = env.reset()
    states = []
    for a in torch.as_tensor(first.action):
        states.append(td["observation"])
        td["action"] = a
        td = env.step(td)["next"]
    assert torch.allclose(torch.stack(states), torch.as_tensor(first.state), atol=1e-5)


def test_out_of_range_demo_actions_are_refused(demo_dataset):
    from torchrl.data import Bounded

    from torchrl_d2r.rl.transitions import check_demo_actions, demo_transitions, transition_keys

    spec = Bounded(-torch.ones(4), torch.ones(4))
    data = demo_transitions(demo_dataset, transition_keys(False), pixels=False, action_spec=spec)
    assert data["action"].abs().max() <= 1.0
    raw = data["action"].clone()
    raw[7, 2] = 3.5  # what a dataset from before the fix held
    with pytest.raises(ValueError, match=r"1 of \d+ demo actions lie outside the action space.*row 7, dim 2: "
                                         r"3\.500.*d2r collect --overwrite"):
        check_demo_actions(raw, spec, "old-demos")


def test_demo_transitions_reward_timing(demo_dataset):
    """Episode-end demos pay 1 at their last (successful) step only; per-step demos pay the success flag at
    every step, as a per-step reward source pays the online episodes."""
    from torchrl_d2r.rl.transitions import demo_transitions, transition_keys

    keys = transition_keys(False) + [("next", "success")]
    end = demo_transitions(demo_dataset, keys, pixels=False)
    step = demo_transitions(demo_dataset, keys, pixels=False, reward_mode="per_step")
    success = step["next", "success"].float()
    assert torch.equal(step["next", "reward"], success)
    assert (success.sum() > end["next", "reward"].sum()) and end["next", "reward"].sum() == 3  # 3 demos
    assert torch.equal(end["next", "reward"], (end["next", "done"] & end["next", "success"]).float())
    with pytest.raises(ValueError, match="reward_mode must be one of"):
        demo_transitions(demo_dataset, keys, pixels=False, reward_mode="dense")


@pytest.mark.slow
def test_rendering_only_the_successes_writes_the_frames_of_rendering_every_attempt(monkeypatch):
    """The default collect rolls attempts out without cameras and renders only the successful ones, replayed
    from the same reset: every column (state, action, both camera views, labels) equals rendering while rolling,
    on a task whose scripted policy fails often (box-close, seed 0: 5 of the first 8 attempts)."""
    from torchrl_d2r.data import collect

    written = {}

    def capture(out, episodes, **kwargs):
        written[out] = list(episodes)
        return Path(out)

    monkeypatch.setattr(collect, "write_lerobot_dataset", capture)
    monkeypatch.setattr(collect, "write_sidecar", lambda *a, **k: None)
    results = {mode: collect.collect_scripted_demos("metaworld/box-close", 3, f"/nonexistent/{mode}", shadows=False,
                                                    critic_size=32, policy_pixels=True, policy_size=16,
                                                    progress=False, render=mode)
               for mode in ("always", "successes")}
    assert results["always"].rejected == results["successes"].rejected > 0
    always, successes = written["/nonexistent/always"], written["/nonexistent/successes"]
    assert len(always) == len(successes) == 3
    for a, b in zip(always, successes):
        assert a.keys() == b.keys()
        for key in a:
            assert np.array_equal(a[key], b[key]), key
    with pytest.raises(ValueError, match="render must be"):
        collect.collect_scripted_demos("metaworld/box-close", 1, "/nonexistent/x", render="never")


def test_the_demo_buffer_survives_pickle(demo_dataset):
    """A pickled buffer is how multi-process collectors and Ray ship it: the class is importable by name and the
    copy samples the same data."""
    import pickle

    from torchrl_d2r.data.demo_replay_buffer import DemoReplayBuffer

    rb = load_demo_buffer(demo_dataset, progress=False, batch_size=4)
    copy = pickle.loads(pickle.dumps(rb))
    assert type(copy) is DemoReplayBuffer and len(copy) == len(rb)
    assert (copy[:5]["observation"] == rb[:5]["observation"]).all()
