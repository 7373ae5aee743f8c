"""A ``TransformedEnv`` whose ``set_seed`` also seeds its transforms."""
from __future__ import annotations

from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.transforms import Transform

__all__ = ["SeedingTransformedEnv", "seed_transforms"]


def seed_transforms(transform: Transform, seed: int) -> None:
    """Calls ``set_seed(seed)`` on every transform in ``transform`` (a ``Compose`` is walked) that has one."""
    parts = list(transform) if isinstance(transform, Compose) else [transform]
    for t in parts:
        if isinstance(t, Compose):
            seed_transforms(t, seed)
            continue
        hook = getattr(type(t), "set_seed", None)
        if callable(hook):
            t.set_seed(seed)


class SeedingTransformedEnv(TransformedEnv):
    """:class:`~torchrl.envs.TransformedEnv` whose :meth:`set_seed` seeds its random transforms too.

    TorchRL 0.14.1's ``TransformedEnv.set_seed`` seeds the base env only (``Transform`` has no seeding hook),
    so a transform with its own random draws — :class:`~torchrl_d2r.transforms.ConfusionModelReward` — would
    draw the same sequence in every ``ParallelEnv`` worker, whatever seed each worker gets. Here
    ``set_seed(seed)`` first calls ``set_seed(seed)`` on each transform that defines it (with the seed this env
    receives: a ``ParallelEnv`` gives each worker its own), then seeds the base env as TorchRL does and returns
    the next seed. Without a ``set_seed`` call nothing changes: the transforms keep the seed they were built with.

    Examples:
        >>> from torchrl.envs import Compose
        >>> from torchrl_d2r.envs import make_env
        >>> from torchrl_d2r.transforms import ConfusionModelReward, RewardHackingMonitor
        >>> env = SeedingTransformedEnv(make_env("metaworld/assembly", reward_mode="none",
        ...                                      info_keys=("grasp_success",)),
        ...                             Compose(ConfusionModelReward("premature"), RewardHackingMonitor()))
        >>> _ = env.set_seed(3)
        >>> env.transform[0].seed
        3
    """

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        if seed is not None:
            seed_transforms(self.transform, int(seed))
        return super().set_seed(seed, static_seed=static_seed)
