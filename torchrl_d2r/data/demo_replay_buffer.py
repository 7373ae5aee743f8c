"""The demo buffer's class: torchrl's ``LeRobotExperienceReplay`` with samples that concatenate with online ones.

A module of its own because ``torchrl.data.datasets`` is slow to import: :func:`~torchrl_d2r.data.load_demo_buffer`
imports it when a buffer is built, so reading demos does not pay for it.
"""
from __future__ import annotations

from torchrl.data.datasets import LeRobotExperienceReplay

__all__ = ["DemoReplayBuffer"]


class DemoReplayBuffer(LeRobotExperienceReplay):
    """:class:`~torchrl.data.datasets.LeRobotExperienceReplay` whose samples carry no ``"index"`` entry.

    ``TensorDictReplayBuffer`` writes the sampled storage indices into every sample, while the online half of
    :class:`~torchrl.data.OfflineToOnlineReplayBuffer` is a plain ``ReplayBuffer`` that does not, so the two
    batches could not be concatenated. The indices stay available through ``sample(return_info=True)``. A module
    level class, so a buffer pickles (multi-process collectors and Ray actors receive it that way).
    """

    def sample(self, batch_size: int | None = None, return_info: bool = False, include_info=None):
        out = super().sample(batch_size, return_info=return_info, include_info=include_info)
        data = out[0] if return_info else out
        data.pop("index", None)
        return out
