"""The tiny model in the critic's format: its "0"/"1" rows calibrated so that every critic answer is a digit.

Its own module (not :mod:`torchrl_d2r.vlm.tiny`): it loads the model through
:class:`~torchrl_d2r.vlm.transformers_backend.TransformersVLM`, which itself asks :mod:`~torchrl_d2r.vlm.tiny`
whether a folder holds random weights; here the dependency runs one way.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from torchrl_d2r.vlm.reply_format import write_reply_format
from torchrl_d2r.vlm.tiny import RANDOM_WEIGHTS_MARKER
from torchrl_d2r.vlm.transformers_backend import TransformersVLM

__all__ = ["make_answers_in_format"]


def make_answers_in_format(model_dir: str | Path, queries: Sequence[Sequence], *, spread: float = 1.5,
                           margin: float = 12.0) -> dict:
    """Rewrites a tiny model's "0" and "1" output rows so that its greedy answer to the calibration prompts (and
    prompts like them) is always a digit, and P("1") varies with the prompt on both sides of 0.5.

    At the answer position the random model's last hidden state h is nearly the same for every prompt that ends
    alike (the chat template's answer turn): h = h̄ + δ, with δ moved a little by the images and the words. The
    digit rows read ``α·û`` (û = h̄/|h̄|: a logit ``margin`` above every other token's on the calibration prompts)
    plus ``±β·v`` along the direction v in which the words move δ most (the top principal component of δ with
    each clip's mean over the prompt groups removed), scaled so that the logit gap "1" − "0" has standard deviation
    ``spread`` over all the prompts and median 0 over the first group. The rest of the network stays random: the
    decisions mean nothing, but every answer path sees answers in the asked format. Its generations are marked
    to follow the meta-critic's reply format (:func:`~torchrl_d2r.vlm.reply_format.write_reply_format`), so that
    its proposals parse too. The folder's ``RANDOM_WEIGHTS.md`` says so.

    Args:
        model_dir: a folder written by :func:`build_tiny_qwen3_vl` (rewritten in place).
        queries: groups of :class:`~torchrl_d2r.vlm.base.Query`, one group per instruction, the same clips in the
            same order in every group; P("1") is centred on the first group (the critic's
            :func:`~torchrl_d2r.critics.tiny_in_format.build_in_format_tiny_model` builds them from its prompts).

    Keyword Args:
        spread: the standard deviation of the logit gap over the calibration prompts.
        margin: how far the digits' logits stay above every other token's on them.

    Returns:
        What the calibration measured: the gap's mean and spread, the P("1") range and the digits' lowest margin.
    """
    model_dir = Path(model_dir)
    groups = [list(g) for g in queries]
    if not groups or len({len(g) for g in groups}) != 1 or not groups[0]:
        raise ValueError("make_answers_in_format: give one non-empty group of queries per instruction, all the "
                         "same length (the same clips in each).")
    # one prompt per forward, no shared prefix: every lm_head call is one prompt's answer position
    vlm = TransformersVLM(model_dir, device="cpu", batch_size=1, shared_prefix=False, prefix_cache_size=0,
                          vision_cache_size=0)
    model = vlm.model
    seen: list[torch.Tensor] = []
    hook = model.lm_head.register_forward_hook(lambda m, args, out: seen.append(args[0][:, -1].detach().clone()))
    try:
        states = []
        for group in groups:
            seen.clear()
            vlm.score(group)
            if len(seen) != len(group):
                raise RuntimeError(f"make_answers_in_format: {len(seen)} answer positions for {len(group)} prompts")
            states.append(torch.cat(seen))
    finally:
        hook.remove()
    grid = torch.stack(states).double()  # [instructions, clips, hidden]
    h = grid.flatten(0, 1)
    mean = h.mean(0)
    u = mean / mean.norm()
    # the direction the instruction moves h most (each clip's mean over instructions removed): the readout then
    # depends on the words as much as the model allows, and on the clip along the same direction
    by_words = (grid - grid.mean(0, keepdim=True)).flatten(0, 1)
    by_words = by_words - by_words @ u[:, None] * u[None, :]
    v = torch.linalg.svd(by_words, full_matrices=False).Vh[0]
    proj = h @ v
    beta = spread / (2 * proj.std().item())
    weight = model.lm_head.weight.data
    ids = {d: vlm.processor.tokenizer.convert_tokens_to_ids(d) for d in "01"}
    others = torch.ones(weight.shape[0], dtype=torch.bool)
    others[list(ids.values())] = False
    top_other = (h @ weight[others].double().T).max().item()
    alpha = (top_other + margin + spread * 3) / (h @ u).min().item()
    # the gap is centred on the first group (the optimizer's initial instruction, calibrating for a task): P("1")
    # then straddles 0.5 over the clips before any rewrite
    first = grid[0]
    centre = beta * (first @ v).median().item() / (first @ u).mean().item()
    weight[ids["1"]] = (alpha * u + beta * v - centre * u).to(weight.dtype)
    weight[ids["0"]] = (alpha * u - beta * v + centre * u).to(weight.dtype)
    gap = (h @ (weight[ids["1"]] - weight[ids["0"]]).double()).numpy()
    digits = torch.minimum(h @ weight[ids["1"]].double(), h @ weight[ids["0"]].double())
    model.save_pretrained(model_dir)
    marker = model_dir / RANDOM_WEIGHTS_MARKER
    marker.write_text(marker.read_text() + '\nIn format: its "0" and "1" output rows were set so that it answers the '
                      "critic prompt with a digit (make_answers_in_format), and its generations follow the "
                      "meta-critic's reply format (constrained, vlm/reply_format.py); the rest is random.\n")
    write_reply_format(model_dir)
    return {"gap_mean": float(np.mean(gap)), "gap_std": float(np.std(gap)),
            "p1_range": (float(1 / (1 + np.exp(-gap.min()))), float(1 / (1 + np.exp(-gap.max())))),
            "margin": float((digits - top_other).min().item())}
