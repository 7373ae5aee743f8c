"""One gradient update of a loss module, and DrQ's update-time pixel augmentation of a sampled batch."""
from __future__ import annotations

from tensordict import TensorDictBase

__all__ = ["optimize_step", "augment_pixels"]


def optimize_step(loss, batch: TensorDictBase, optimizers, updater=None) -> TensorDictBase:
    """One gradient update: ``loss(batch)``, one backward of the sum of its ``loss_*`` outputs, a step of every
    optimizer, then the target networks' soft update. Each loss term reaches only its own network's parameters,
    so one backward serves every optimizer. Returns the loss outputs.

    Examples:
        >>> updater = SoftUpdate(loss, tau=0.01)  # doctest: +SKIP
        >>> out = optimize_step(loss, rb.sample(), [qvalue_optim, actor_optim], updater)  # doctest: +SKIP
    """
    out = loss(batch)
    for opt in optimizers:
        opt.zero_grad()
    sum(out[k] for k in out.keys() if k.startswith("loss_")).backward()
    for opt in optimizers:
        opt.step()
    if updater is not None:
        updater.step()
    return out


def augment_pixels(batch: TensorDictBase, *, pad: int = 4) -> TensorDictBase:
    """DrQ's random shift (replicate-pad ``pad`` px, random crop back) of a sampled batch's ``"pixels"`` and
    ``("next", "pixels")``, in place — IBRL's and RLPD's update-time augmentation, applied to the batch so that
    acting and evaluation see the true frames. Batches without pixels pass through."""
    from torchrl_d2r.objectives.networks import RandomShift

    shift = RandomShift(pad)
    for key in ("pixels", ("next", "pixels")):
        if key in batch.keys(True):
            batch.set(key, shift(batch.get(key)))
    return batch
