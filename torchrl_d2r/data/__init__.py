"""Demonstrations: LeRobot v3 datasets (recorded, converted, read), TorchRL demo buffers and the prefix-clip
dataset D_sub. Episodes as the learners' (n-step) transitions are :mod:`torchrl_d2r.rl.transitions`."""
from __future__ import annotations

from torchrl_d2r.data.collect import CollectResult, collect_scripted_demos, policy_image_key
from torchrl_d2r.data.d_sub import DSubSelection, load_d_sub
from torchrl_d2r.data.demo_buffer import load_demo_buffer, read_demo_transitions
from torchrl_d2r.data.demos import DemoEpisode, read_demo_episodes
from torchrl_d2r.data.lerobot_io import demo_features, open_lerobot_dataset, write_lerobot_dataset
from torchrl_d2r.data.prefix_clips import (PrefixClip, PrefixClipDataset, clip_frame_indices, frame_labels,
                                           sticky_labels)

__all__ = [
    "CollectResult",
    "DSubSelection",
    "DemoEpisode",
    "PrefixClip",
    "PrefixClipDataset",
    "clip_frame_indices",
    "collect_scripted_demos",
    "demo_features",
    "frame_labels",
    "load_d_sub",
    "load_demo_buffer",
    "open_lerobot_dataset",
    "policy_image_key",
    "read_demo_episodes",
    "read_demo_transitions",
    "sticky_labels",
    "write_lerobot_dataset",
]
