"""Reading demos decodes video in batches and reads each column once: the loaded tensors must be exactly those
of a straightforward per-frame read through lerobot's ``LeRobotDataset[i]`` (how the project read them before).
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from torchrl_d2r.data import demos as demos_module
from torchrl_d2r.data import load_demo_buffer, read_demo_episodes, read_demo_transitions
from torchrl_d2r.data.lerobot_io import (IMAGE_PREFIX, REWARD_KEY, STATE_KEY, SUCCESS_KEY, dataset_features,
                                         open_lerobot_dataset)


def _per_frame_reference(path, cameras, *, episodes=None, frame_stride=1, frame_size=None):
    """One lerobot item per kept frame, every column taken from that item: episode -> arrays."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/reference", root=path, return_uint8=True)
    hf = ds.hf_dataset.with_format("numpy")
    ep, frame = np.asarray(hf["episode_index"]), np.asarray(hf["frame_index"])
    out = {}
    for e in sorted(set(ep.tolist())) if episodes is None else episodes:
        rows = np.flatnonzero(ep == e)
        rows = rows[np.argsort(frame[rows])][::frame_stride]
        items = [ds[int(i)] for i in rows]
        images = {}
        for c in cameras:
            frames = [item[IMAGE_PREFIX + c].permute(1, 2, 0).numpy() for item in items]
            if frame_size is not None:
                frames = [cv2.resize(f, (frame_size, frame_size), interpolation=cv2.INTER_AREA) for f in frames]
            images[c] = np.stack(frames)
        column = lambda key: torch.stack([item[key] for item in items]).numpy()  # noqa: E731
        out[e] = dict(images=images, state=column(STATE_KEY), action=column("action"),
                      success=column(SUCCESS_KEY).reshape(-1), reward=column(REWARD_KEY).reshape(-1),
                      task=items[0]["task"])
    return out


def _assert_same(episodes, reference, *, strided=False):
    assert [d.episode_index for d in episodes] == list(reference)
    for d in episodes:
        ref = reference[d.episode_index]
        assert set(d.images) == set(ref["images"])
        for c, frames in d.images.items():
            assert frames.dtype == ref["images"][c].dtype and frames.shape == ref["images"][c].shape
            assert np.array_equal(frames, ref["images"][c]), f"episode {d.episode_index}, camera {c}"
        assert np.array_equal(d.state, ref["state"]) and d.task == ref["task"]
        if not strided:
            assert np.array_equal(d.action, ref["action"]) and np.array_equal(d.reward, ref["reward"])
            assert np.array_equal(d.success, ref["success"].astype(bool))


@pytest.fixture(scope="module")
def reference(demo_dataset):
    return _per_frame_reference(demo_dataset, ["corner2", "corner2_84"])


@pytest.mark.parametrize("chunk", [None, 7])
def test_batch_decoding_matches_the_per_frame_read(demo_dataset, reference, chunk, monkeypatch):
    """Both cameras (224 and 84 px, AV1 video) of every episode; chunk=7 splits the episodes into decoder calls
    that start and end mid-episode."""
    if chunk is not None:
        monkeypatch.setattr(demos_module, "_DECODE_CHUNK", chunk)
    _assert_same(read_demo_episodes(demo_dataset, progress=False), reference)


def test_episode_order_stride_and_resize_match_the_per_frame_read(demo_dataset):
    got = read_demo_episodes(demo_dataset, cameras=["corner2"], episodes=[2, 0], frame_stride=3, frame_size=64,
                             progress=False)
    ref = _per_frame_reference(demo_dataset, ["corner2"], episodes=[2, 0], frame_stride=3, frame_size=64)
    _assert_same(got, ref, strided=True)


def test_image_features_match_the_per_frame_read(tmp_path):
    """Cameras stored as images in the parquet table (``dtype: image``), not as video."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {STATE_KEY: {"dtype": "float32", "shape": (3,), "names": None},
             "action": {"dtype": "float32", "shape": (2,), "names": None},
             SUCCESS_KEY: {"dtype": "bool", "shape": (1,), "names": None},
             REWARD_KEY: {"dtype": "float32", "shape": (1,), "names": None},
             IMAGE_PREFIX + "top": {"dtype": "image", "shape": (16, 16, 3), "names": ["height", "width", "channels"]}}
    ds = LeRobotDataset.create("local/images", fps=10, features=feats, root=tmp_path / "images", use_videos=False)
    rng = np.random.default_rng(0)
    for T in (6, 4):
        for t in range(T):
            ds.add_frame({STATE_KEY: rng.normal(size=3).astype(np.float32),
                          "action": rng.normal(size=2).astype(np.float32),
                          SUCCESS_KEY: np.array([t == T - 1]), REWARD_KEY: np.array([float(t == T - 1)], np.float32),
                          IMAGE_PREFIX + "top": rng.integers(0, 256, (16, 16, 3), dtype=np.uint8), "task": "look"})
        ds.save_episode(parallel_encoding=False)
    ds.finalize()
    got = read_demo_episodes(tmp_path / "images", progress=False)
    _assert_same(got, _per_frame_reference(tmp_path / "images", ["top"]))


def test_demo_transitions_are_the_demo_buffers_storage(demo_dataset):
    """What the recipes store (no buffer in between) equals what the demo buffer holds, entry for entry."""
    kwargs = dict(critic_camera="corner2", policy_camera="corner2_84", progress=False)
    direct = read_demo_transitions(demo_dataset, **kwargs)
    stored = load_demo_buffer(demo_dataset, **kwargs)[:]
    assert direct.batch_size == stored.batch_size == (300,)
    keys = set(stored.keys(True, True)) - {"language_instruction"}
    assert set(direct.keys(True, True)) - {"language_instruction"} == keys
    for key in keys:
        a, b = direct.get(key), stored.get(key)
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), key
    assert direct.get("language_instruction").tolist() == stored.get("language_instruction").tolist()
    # the RLPD recipe's offline half wraps the transitions as its storage instead of copying them into a new one:
    # the same draws give the same batches
    from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorStorage

    data = direct.exclude("language_instruction")
    copied = ReplayBuffer(storage=LazyTensorStorage(len(data)))
    copied.extend(data)
    wrapped = ReplayBuffer(storage=TensorStorage(data))
    assert len(wrapped) == len(copied) == 300
    torch.manual_seed(1)
    a = copied.sample(64)
    torch.manual_seed(1)
    b = wrapped.sample(64)
    assert (a == b).all()


def test_dataset_features_without_opening_the_dataset(demo_dataset, tmp_path):
    assert dataset_features(demo_dataset) == open_lerobot_dataset(demo_dataset).meta.features
    with pytest.raises(FileNotFoundError, match="does not exist"):
        dataset_features(tmp_path / "nope")
