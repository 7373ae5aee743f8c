"""LeRobot v3 datasets this project did not write, in shapes unlike ours, as recorded with LeRobot on a robot.

The datasets are written by lerobot's own ``LeRobotDataset.create``/``add_frame``/``save_episode`` (no d2r.json
sidecar): another camera name, 240x320 frames, 15 fps, 3 episodes of different lengths, no success column.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from torchrl_d2r.cli import _as_flags, build_parser, main
from torchrl_d2r.critics import preset, resize_frames
from torchrl_d2r.data import PrefixClipDataset, clip_frame_indices, load_demo_buffer, read_demo_episodes
from torchrl_d2r.data.episode_lists import parse_episodes

LENGTHS = (17, 29, 23)
H, W, FPS = 240, 320, 15
TASK = "Cover the pot with the lid."


def _frame(e: int, t: int) -> np.ndarray:
    """Left half: the episode (40 + 60 e); right half: the time step (5 + 8 t). Both survive video coding."""
    img = np.zeros((H, W, 3), np.uint8)
    img[:, : W // 2] = 40 + 60 * e
    img[:, W // 2:] = min(250, 5 + 8 * t)
    return img


def _write(root, *, cameras=("observation.images.front",), reward: bool = False):
    """A dataset as LeRobot's recorder writes one on a robot: state, action, video cameras, a task string."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {"observation.state": {"dtype": "float32", "shape": (7,), "names": None},
             "action": {"dtype": "float32", "shape": (7,), "names": None}}
    for cam in cameras:
        feats[cam] = {"dtype": "video", "shape": (H, W, 3), "names": ["height", "width", "channels"]}
    if reward:
        feats["next.reward"] = {"dtype": "float32", "shape": (1,), "names": None}
    ds = LeRobotDataset.create("someone/franka_lid", fps=FPS, features=feats, root=root, robot_type="franka",
                               use_videos=True)
    rng = np.random.default_rng(0)
    for e, T in enumerate(LENGTHS):
        for t in range(T):
            frame = {"observation.state": rng.normal(size=7).astype(np.float32),
                     "action": rng.normal(size=7).astype(np.float32), "task": TASK}
            for cam in cameras:
                frame[cam] = _frame(e, t)
            if reward:  # a recorded sparse reward: 1 over the last 4 steps
                frame["next.reward"] = np.array([float(t >= T - 4)], np.float32)
            ds.add_frame(frame)
        ds.save_episode(parallel_encoding=False)
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def robot_dataset(tmp_path_factory):
    return _write(tmp_path_factory.mktemp("foreign") / "franka_lid")


@pytest.fixture(scope="module")
def two_camera_dataset(tmp_path_factory):
    return _write(tmp_path_factory.mktemp("foreign2") / "franka_lid_2cams",
                  cameras=("observation.images.front", "observation.images.wrist"), reward=True)


def test_no_labels_is_an_error_naming_both_rules(robot_dataset):
    with pytest.raises(ValueError) as err:
        read_demo_episodes(robot_dataset, progress=False)
    msg = str(err.value)
    assert "'next.success' is missing" in msg and "success_last_k=K" in msg and "success_reward_above=X" in msg
    # every argument it mentions, `d2r evaluate` shows as its flag
    shown = _as_flags(msg, build_parser().parse_args(["evaluate", "--demos", "d", "--critic", "c"]).parameter_flags)
    for arg, flag in (("success_last_k=K", "--success-last-k K"),
                      ("success_reward_above=X", "--success-reward-above X"),
                      ("success_key=FEATURE", "--success-key FEATURE")):
        assert arg in msg and "--" not in msg and flag in shown and arg not in shown


def test_frames_any_resolution_episodes_of_different_lengths(robot_dataset):
    raw = read_demo_episodes(robot_dataset, cameras=["observation.images.front"], success_last_k=5, progress=False)
    assert [len(d) for d in raw] == list(LENGTHS) and [d.episode_index for d in raw] == [0, 1, 2]
    assert raw[0].images["front"].shape == (LENGTHS[0], H, W, 3) and raw[0].task == TASK
    # frames are in time order and belong to their episode (video coding error only)
    for e, d in enumerate(raw):
        left = d.images["front"][:, :, : W // 2].mean(axis=(1, 2, 3))
        right = d.images["front"][:, :, W // 2 + 8:].mean(axis=(1, 2, 3))
        assert np.abs(left - (40 + 60 * e)).max() < 6
        assert np.abs(right - np.minimum(250, 5 + 8 * np.arange(len(d)))).max() < 6
    # resized at read time exactly as the critic resizes
    small = read_demo_episodes(robot_dataset, cameras=["front"], success_last_k=5, frame_size=224, progress=False)
    for a, b in zip(raw, small):
        assert b.images["front"].shape == (len(a), 224, 224, 3)
        assert np.array_equal(b.images["front"], resize_frames(a.images["front"], 224))


def test_last_k_rule_and_clip_indices_per_episode(robot_dataset):
    demos = read_demo_episodes(robot_dataset, cameras=["front"], success_last_k=5, frame_size=32, progress=False)
    d_sub = PrefixClipDataset(demos, camera="front", num_demos=2, num_test=1, success_once_is_enough=False)
    assert len(d_sub) == sum(LENGTHS)
    for i, T in enumerate(LENGTHS):
        clips = [c for c in d_sub if c.demo == i]
        assert [c.t for c in clips] == list(range(T))
        # the official clip indices, within each episode's own length
        assert all(c.frame_indices == clip_frame_indices(c.t) and max(c.frame_indices) < T for c in clips)
        assert [c.label for c in clips] == [t >= T - 5 for t in range(T)]  # exactly the last K frames
    assert sum(c.label for c in d_sub.split("test")) == 5
    with pytest.raises(ValueError, match="has 17 frames; success_last_k=17"):
        read_demo_episodes(robot_dataset, cameras=[], success_last_k=17, progress=False)


def test_reward_threshold_rule_and_camera_choice(two_camera_dataset):
    with pytest.raises(ValueError, match=r"2 image features \(observation.images.front, observation.images.wrist\)"
                                         r".*camera=NAME"):
        main_or_raise(["--demos", str(two_camera_dataset)])
    demos = read_demo_episodes(two_camera_dataset, cameras=["wrist"], success_reward_above=0.5, progress=False)
    for d, T in zip(demos, LENGTHS):
        assert d.success.tolist() == [t >= T - 4 for t in range(T)]  # next.reward > 0.5
        d_sub = PrefixClipDataset([d], camera="wrist", num_demos=1)
        assert d_sub.labels().tolist() == [t >= T - 3 for t in range(T)]  # the frames that show those states
    with pytest.raises(ValueError, match="one label rule"):
        read_demo_episodes(two_camera_dataset, success_reward_above=0.5, success_last_k=3, progress=False)


def main_or_raise(dsub_args):
    """_load_d_sub as the CLI calls it, raising its errors (to match them): D_sub and the task text."""
    from torchrl_d2r.cli import _load_d_sub, build_parser

    args = build_parser().parse_args(["evaluate", "--critic", "unused", *dsub_args])
    selection, _ = _load_d_sub(args)
    return selection.d_sub, selection.task


@pytest.mark.slow
def test_cli_evaluate_on_a_real_robot_dataset(robot_dataset, tiny_vlm_path, tmp_path, capsys):
    report = tmp_path / "eval.json"
    base = ["evaluate", "--demos", str(robot_dataset), "--critic", str(tiny_vlm_path), "--real-robot"]
    # without a label rule: the error names both rules' flags
    assert main([*base, "--instruction", "generic"]) == 2
    err = capsys.readouterr().err
    assert "--success-last-k" in err and "--success-reward-above" in err
    # the only camera is picked; 3 episodes: all optimize, no test split, and both are said
    assert main([*base, "--instruction", "preset:real/lid-on-pot", "--success-last-k", "5", "--json",
                 str(report)]) == 0
    out = capsys.readouterr().out
    assert "camera 'front'" in out and "lengths [17, 29, 23]" in out and "last 5 frames" in out
    assert "--num-test 0; the default is 5" in out
    got = json.loads(report.read_text())
    assert got["instruction"] == preset("real/lid-on-pot") and "test" not in got
    c = got["optimize"]["confusion"]
    assert (c["positives"], c["negatives"]) == (15, sum(LENGTHS) - 15)
    # the full feature name and the short one are both accepted
    for cam in ("observation.images.front", "front"):
        d_sub, task = main_or_raise(["--demos", str(robot_dataset), "--camera", cam, "--success-last-k", "5"])
        assert d_sub.camera == "front" and task == "Cover the pot with the lid"
        assert d_sub.demos[0].images["front"].shape[1:] == (224, 224, 3)
    with pytest.raises(ValueError, match=r"missing camera feature 'observation.images.wrist'.*"
                                         r"observation.images.front"):
        main_or_raise(["--demos", str(robot_dataset), "--camera", "wrist", "--success-last-k", "5"])


def test_cli_episode_selection_and_split_sizes(robot_dataset, capsys):
    common = ["--demos", str(robot_dataset), "--success-last-k", "3", "--frame-size", "32"]
    d_sub, _ = main_or_raise([*common, "--episodes", "2,0", "--num-demos", "1", "--num-test", "1"])
    assert [d.episode_index for d in d_sub.demos] == [2, 0]
    assert {c.episode_index for c in d_sub.split("optimize")} == {2}
    assert {c.episode_index for c in d_sub.split("test")} == {0}
    # a 1-episode selection: the default 3 optimization demos become 1, and that is said
    d_sub, _ = main_or_raise([*common, "--episodes", "1"])
    assert d_sub.num_demos == 1 and d_sub.num_test == 0 and len(d_sub) == LENGTHS[1]
    assert "all are optimization demos (--num-demos 1; the default is 3)" in capsys.readouterr().out
    with pytest.raises(ValueError, match=r"num_demos=3: the selection episodes=0,1 has 2 episode"):
        main_or_raise([*common, "--episodes", "0,1", "--num-demos", "3"])
    with pytest.raises(ValueError, match=r"num_test=2: .* 0 after the 3 optimization demos \(`num_demos`\); "
                                         r"pass num_test=0"):
        main_or_raise([*common, "--num-test", "2"])
    with pytest.raises(ValueError, match=r"episode\(s\) \[7\] do not exist; the dataset has episodes 0-2 "
                                         r"\(`episodes`\)"):
        main_or_raise([*common, "--episodes", "0,7"])
    assert parse_episodes("0-2, 5") == [0, 1, 2, 5]
    with pytest.raises(ValueError, match="episodes=a-b: 'a-b' is not an episode index"):
        parse_episodes("a-b")


def test_cli_optimize_on_a_real_robot_dataset(robot_dataset, tiny_vlm_path, tmp_path):
    run = tmp_path / "run"
    assert main(["optimize", "--demos", str(robot_dataset), "--critic", str(tiny_vlm_path), "--meta",
                 str(tiny_vlm_path), "--real-robot", "--camera", "observation.images.front", "--success-last-k", "5",
                 "--episodes", "0,2", "--num-demos", "1", "--num-test", "1", "--frame-size", "64", "--steps", "1",
                 "--restarts", "1", "--max-new-tokens", "4", "--out", str(run)]) == 0
    best = json.loads((run / "best.json").read_text())
    assert best["initial"]["instruction"] == ("Evaluate the behavior of this robot. The robot was instructed with "
                                              "the task: Cover the pot with the lid.")
    assert best["initial"]["confusion"]["positives"] == 5
    assert best["initial"]["test_confusion"]["positives"] + best["initial"]["test_confusion"]["negatives"] == 23


def test_demo_buffer_on_a_real_robot_dataset(robot_dataset):
    rb = load_demo_buffer(robot_dataset, critic_camera="observation.images.front", frame_size=48, success_last_k=5,
                          progress=False)
    data = rb[:]
    assert len(rb) == sum(LENGTHS) and data["critic_pixels"].shape[1:] == (48, 48, 3)
    ends = torch.nonzero(data["next", "done"].squeeze(-1)).squeeze(-1).tolist()
    assert ends == list(np.cumsum(LENGTHS) - 1)
    # no next.reward in the dataset: 1 at the last step of each (successful) episode, as the critic pays it
    assert data["next", "reward"].squeeze(-1).nonzero().squeeze(-1).tolist() == ends
    assert data["next", "success"].sum() == 3 * 6  # the last K + 1 rows: the states after the last K + 1 actions


def test_frame_stride_keeps_labels_aligned(robot_dataset, capsys):
    """Every N-th frame of a high-fps recording: the kept frames are the recorded ones, and each kept frame's
    label is the success of its own state (the last-K rule counts recorded frames)."""
    full = read_demo_episodes(robot_dataset, cameras=["front"], success_last_k=7, frame_size=32, progress=False)
    strided = read_demo_episodes(robot_dataset, cameras=["front"], success_last_k=7, frame_size=32, frame_stride=3,
                                 progress=False)
    for a, b, T in zip(full, strided, LENGTHS):
        kept = np.arange(0, T, 3)
        assert np.array_equal(b.images["front"], a.images["front"][kept])
        assert np.array_equal(b.state, a.state[kept]) and b.action is None and b.reward is None
        d_full = PrefixClipDataset([a], camera="front", num_demos=1, success_once_is_enough=False)
        d_strided = PrefixClipDataset([b], camera="front", num_demos=1, success_once_is_enough=False)
        assert d_strided.labels().tolist() == d_full.labels()[kept].tolist() == (kept >= T - 7).tolist()
    d_sub, _ = main_or_raise(["--demos", str(robot_dataset), "--success-last-k", "7", "--frame-size", "32",
                              "--frame-stride", "3"])
    assert [len(d) for d in d_sub.demos] == [len(range(0, T, 3)) for T in LENGTHS]
    assert "every 3-th frame" in capsys.readouterr().out
    with pytest.raises(ValueError, match="frame_stride must be >= 1, got 0"):
        read_demo_episodes(robot_dataset, cameras=[], success_last_k=3, frame_stride=0, progress=False)


def test_load_d_sub_is_the_cli_selection_as_a_library_call(robot_dataset):
    """``load_d_sub`` (what ``d2r optimize/evaluate`` run on ``--demos``): an episode list or its text choose the
    same clips, the shrunk defaults come back as notes, the split's episodes and the task text are reported."""
    from torchrl_d2r.data import load_d_sub

    common = dict(success_last_k=3, frame_size=32, progress=False)
    sel = load_d_sub(robot_dataset, episodes=[2, 0], num_demos=1, **common)
    assert sel.camera == "front" and sel.task == TASK.rstrip(".") and sel.dataset_task is None
    assert sel.episodes == [2, 0] and sel.optimize_episodes == [2] and sel.test_episodes == [0]
    assert (sel.num_demos, sel.num_test) == (1, 1) and [d.episode_index for d in sel.d_sub.demos] == [2, 0]
    assert len(sel.notes) == 1 and "held-out test split of 1 demo(s) (num_test=1; the default is 5)" in sel.notes[0]
    assert "camera 'front'" in sel.summary and f"lengths {[LENGTHS[2], LENGTHS[0]]}" in sel.summary
    text = load_d_sub(robot_dataset, episodes="2,0", num_demos=1, **common)
    assert text.d_sub.labels().tolist() == sel.d_sub.labels().tolist()
    assert load_d_sub(robot_dataset, first_demo=1, task_description="Lid on. ", **common).task == "Lid on"
    with pytest.raises(ValueError, match=r"first_demo=1 and episodes=0,2 both choose the episodes"):
        load_d_sub(robot_dataset, episodes=[0, 2], first_demo=1, **common)
    with pytest.raises(ValueError, match=r"num_demos=4: the dataset .* has 3 episode\(s\)"):
        load_d_sub(robot_dataset, num_demos=4, **common)


def test_a_library_error_reaches_the_cli_user_as_flags(robot_dataset, capsys):
    """load_d_sub raises with parameter names (tests/test_library_messages.py); `d2r evaluate` prints the same
    error with its flags, and the notes it prints too."""
    from torchrl_d2r.data import load_d_sub

    with pytest.raises(ValueError, match=r"^num_demos=4: the dataset .* pass `num_demos` between 1 and 3\.$"):
        load_d_sub(robot_dataset, num_demos=4, success_last_k=3, frame_size=32, progress=False)
    base = ["evaluate", "--demos", str(robot_dataset), "--critic", "unused", "--instruction", "generic",
            "--success-last-k", "3", "--frame-size", "32"]
    assert main([*base, "--num-demos", "4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("d2r evaluate: error: --num-demos 4: the dataset ")
    assert err[0].endswith("pass --num-demos between 1 and 3.") and "num_demos" not in err[0]
    assert main([*base, "--episodes", "0,1", "--first-demo", "1"]) == 2
    assert "--first-demo 1 and --episodes 0,1 both choose the episodes" in capsys.readouterr().err
