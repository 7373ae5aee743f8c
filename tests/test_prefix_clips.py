"""D_sub: the prefix clips of the official Demo2Reward code."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_d2r.data import DemoEpisode, PrefixClipDataset, clip_frame_indices, frame_labels, sticky_labels

T = 100


# Hand-computed from the official definition: round(j * t / 4), j < min(t + 1, 4), Python's round
# (halves to even), then t.
@pytest.mark.parametrize("t,want", [
    (0, (0, 0)),
    (1, (0, 0, 1)),
    (2, (0, 0, 1, 2)),
    (3, (0, 1, 2, 2, 3)),      # 0.75 -> 1, 1.5 -> 2, 2.25 -> 2
    (6, (0, 2, 3, 4, 6)),      # 1.5 -> 2, 3.0, 4.5 -> 4
    (10, (0, 2, 5, 8, 10)),    # 2.5 -> 2, 5.0, 7.5 -> 8
    (99, (0, 25, 50, 74, 99)),  # 24.75 -> 25, 49.5 -> 50, 74.25 -> 74
])
def test_clip_frame_indices_match_the_official_definition(t, want):
    assert clip_frame_indices(t) == want


def test_clip_frame_indices_invariants():
    for t in range(300):
        idx = clip_frame_indices(t)
        assert len(idx) == min(t + 1, 4) + 1 and idx[-1] == t and idx[0] == 0
        assert list(idx) == sorted(idx) and max(idx) <= t


def test_sticky_labels():
    assert sticky_labels(np.array([0, 1, 0, 0, 1, 0], bool)).tolist() == [0, 1, 1, 1, 1, 1]
    assert sticky_labels(np.zeros(3, bool)).tolist() == [0, 0, 0]


def test_d_sub_from_real_demos(demo_episodes):
    d_sub = PrefixClipDataset(demo_episodes, camera="corner2", num_demos=2, num_test=5)
    assert len(d_sub) == 3 * T  # N x T clips; the test split is capped by the demos available
    opt, test = d_sub.split("optimize"), d_sub.split("test")
    assert len(opt) == 2 * T and len(test) == T and d_sub.num_test == 1
    for clip in d_sub:
        demo = demo_episodes[clip.demo]
        assert clip.frame_indices == clip_frame_indices(clip.t)
        # frame t shows s_t, whose success is row t - 1's next.success
        assert clip.label == bool(sticky_labels(demo.success)[clip.t - 1] if clip.t else False)
        assert clip.episode_index == demo.episode_index
    clip = opt[150]
    assert (clip.demo, clip.t) == (1, 50)
    assert np.array_equal(d_sub.frames(clip), demo_episodes[1].images["corner2"][[0, 12, 25, 38, 50]])
    # a demo's labels: negative at the start, positive at the end
    labels = d_sub.labels("optimize")
    assert not labels[0] and labels[T - 1] and not labels[T] and labels[-1]


def test_success_once_is_enough_can_be_turned_off():
    success = np.array([0, 0, 1, 0, 1, 1, 0], bool)
    demo = DemoEpisode(0, success, {"cam": np.zeros((7, 4, 4, 3), np.uint8)})
    sticky = PrefixClipDataset([demo], camera="cam", num_demos=1)
    raw = PrefixClipDataset([demo], camera="cam", num_demos=1, success_once_is_enough=False)
    assert sticky.labels().tolist() == [0, 0, 0, 1, 1, 1, 1]
    assert raw.labels().tolist() == [0, *success[:-1].tolist()]
    official = PrefixClipDataset([demo], camera="cam", num_demos=1, success_once_is_enough=False, alignment="official")
    assert official.labels().tolist() == success.tolist()
    assert sticky.frame_labels(0).tolist() == sticky.labels().tolist()


def test_label_alignment():
    """next.success row t is the success after frame t's action: the frame showing it is frame t + 1."""
    success = np.array([0, 0, 1, 1], bool)
    assert frame_labels(success).tolist() == [0, 0, 0, 1]
    assert frame_labels(success, "official").tolist() == [0, 0, 1, 1]
    assert frame_labels(np.zeros(0, bool)).tolist() == []
    with pytest.raises(ValueError, match="alignment must be one of"):
        frame_labels(success, "next")
    demo = DemoEpisode(0, success, {"cam": np.zeros((4, 4, 4, 3), np.uint8)})
    with pytest.raises(ValueError, match="alignment must be one of"):
        PrefixClipDataset([demo], camera="cam", num_demos=1, alignment="shifted")
    assert "frame alignment" in repr(PrefixClipDataset([demo], camera="cam", num_demos=1))


def test_split_is_by_demo_order_and_deterministic():
    demos = [DemoEpisode(i, np.array([0, 1], bool), {"cam": np.full((2, 4, 4, 3), i, np.uint8)}) for i in range(10)]
    a = PrefixClipDataset(demos, camera="cam", num_demos=3, num_test=5)
    b = PrefixClipDataset(demos, camera="cam", num_demos=3, num_test=5)
    assert list(a) == list(b)
    assert sorted({c.demo for c in a.split("optimize")}) == [0, 1, 2]
    assert sorted({c.demo for c in a.split("test")}) == [3, 4, 5, 6, 7]
    assert len(a) == 8 * 2  # demos 8 and 9 are in neither split
    assert int(a.frames(a.split("test")[0])[0, 0, 0, 0]) == 3


def test_bad_input():
    demo = DemoEpisode(0, np.array([0, 1], bool), {"cam": np.zeros((2, 4, 4, 3), np.uint8)})
    with pytest.raises(ValueError, match="no demos"):
        PrefixClipDataset([], camera="cam")
    with pytest.raises(ValueError, match="num_demos=3 but 1 demos"):
        PrefixClipDataset([demo], camera="cam", num_demos=3)
    with pytest.raises(ValueError, match="has no camera 'corner2'"):
        PrefixClipDataset([demo], camera="corner2", num_demos=1)


def test_frame_labels_are_the_success_of_the_state_each_frame_shows_in_metaworld(demo_episodes):
    """``d2r collect``'s next.success, aligned by D_sub: replaying the demo's actions in MetaWorld, each frame's
    label equals MetaWorld's own success predicate (``evaluate_state``) on the state that frame shows."""
    from conftest import DEMO_SEED, DEMO_TASK

    from torchrl_d2r.envs import make_env

    demo = demo_episodes[0]
    d_sub = PrefixClipDataset([demo], camera="corner2", num_demos=1, success_once_is_enough=False)
    env = make_env(DEMO_TASK, seed=DEMO_SEED, max_steps=len(demo))
    td = env.reset()
    own = []
    for a in demo.action:  # state s_t is shown by frame t; the predicate reads the state's observation
        mw = env.sim_env.unwrapped
        own.append(bool(mw.evaluate_state(env.last_sim_obs, np.zeros(4))[1]["success"] > 0.5))
        td["action"] = torch.as_tensor(a)
        td = env.step(td)["next"]
    env.close()
    assert any(own) and not own[0]
    assert d_sub.labels().tolist() == own
    first = own.index(True)
    assert official_first(demo) == first - 1  # the official pairing labels the frame before it


def official_first(demo) -> int:
    official = PrefixClipDataset([demo], camera="corner2", num_demos=1, success_once_is_enough=False,
                                 alignment="official")
    return official.labels().tolist().index(True)
