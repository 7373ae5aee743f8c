"""One gradient update of a loss module (optionally under bfloat16 autocast), the recipes' Adam, and DrQ's
update-time pixel augmentation of a sampled batch."""
from __future__ import annotations

import contextlib
import warnings

import torch
from tensordict import TensorDictBase

from torchrl_d2r.objectives.networks import RandomShift

__all__ = ["optimize_step", "augment_pixels", "autocast_dtype", "make_adam"]

_AUTOCAST = {"bfloat16": torch.bfloat16}


def make_adam(params, *, lr: float) -> torch.optim.Adam:
    """Adam with the multi-tensor (``foreach``) implementation, which torch picks by itself only on a GPU: on a CPU
    it does the per-tensor loop's arithmetic with fewer dispatches, so a recipe's update is faster and its steps
    are bitwise those of ``torch.optim.Adam(params, lr=lr)`` (tested on the recipes' agents).

    Examples:
        >>> opt = make_adam(torch.nn.Linear(3, 2).parameters(), lr=1e-3)
        >>> opt.defaults["foreach"], opt.defaults["lr"]
        (True, 0.001)
    """
    return torch.optim.Adam(list(params), lr=lr, foreach=True)


def _native_bf16_cpu() -> bool:
    """Whether this CPU multiplies bfloat16 natively (oneDNN: AVX512-BF16 or AMX)."""
    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


def autocast_dtype(name: str | None, device: torch.device | str = "cpu") -> torch.dtype | None:
    """The dtype of a recipe's ``optim.autocast`` setting (``None``: full float32, the default; ``"bfloat16"``:
    the loss's forward under ``torch.autocast``, so matrix products run in bfloat16 while parameters, optimizer
    state and gradients stay float32). bfloat16 needs no loss scaling; float16 would, and is refused.

    Warns when ``device`` is a CPU without native bfloat16 matrix products (AVX512-BF16 or AMX), where the option
    runs slower, not faster.

    Examples:
        >>> autocast_dtype(None) is None
        True
        >>> autocast_dtype("float16")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: optim.autocast='float16' is not supported: use optim.autocast=bfloat16 ...
    """
    if name is None:
        return None
    if name not in _AUTOCAST:
        raise ValueError(f"optim.autocast={name!r} is not supported: use optim.autocast=bfloat16 (or null for "
                         "float32); float16 would need loss scaling.")
    if torch.device(device).type == "cpu" and not _native_bf16_cpu():
        warnings.warn("optim.autocast=bfloat16 on a CPU without native bfloat16 matrix products (AVX512-BF16 or "
                      "AMX): the updates will be slower than in float32; set optim.autocast=null.", stacklevel=2)
    return _AUTOCAST[name]


def optimize_step(loss, batch: TensorDictBase, optimizers, updater=None, *,
                  autocast: torch.dtype | None = None) -> TensorDictBase:
    """One gradient update: ``loss(batch)``, one backward of the sum of its ``loss_*`` outputs, a step of every
    optimizer, then the target networks' soft update. Each loss term reaches only its own network's parameters,
    so one backward serves every optimizer. Returns the loss outputs.

    Args:
        loss: the loss module; ``batch``: a sampled batch; ``optimizers``: stepped after the backward;
            ``updater``: the target networks' soft update (``None``: none).

    Keyword Args:
        autocast: run the loss's forward under ``torch.autocast(dtype=autocast)`` on the batch's device
            (:func:`autocast_dtype`); the backward, the optimizer steps and the soft update stay in the
            parameters' float32. ``None`` (default): no autocast, the seeded runs' numbers.

    Examples:
        >>> updater = SoftUpdate(loss, tau=0.01)  # doctest: +SKIP
        >>> out = optimize_step(loss, rb.sample(), [qvalue_optim, actor_optim], updater)  # doctest: +SKIP
    """
    context = (torch.autocast(device_type=batch.device.type if batch.device is not None else "cpu", dtype=autocast)
               if autocast is not None else contextlib.nullcontext())
    with context:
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
    shift = RandomShift(pad)
    for key in ("pixels", ("next", "pixels")):
        if key in batch.keys(True):
            batch.set(key, shift(batch.get(key)))
    return batch
