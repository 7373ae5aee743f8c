"""Shared-prefix scoring for Qwen3-VL in transformers: a clip's image prefix is computed once and every
instruction is scored as a short suffix on top of its key/value cache.

In the critic's prompt the frames come before the instruction, so everything up to the instruction
(system prompt, the frames, the text before it) is the same for every candidate. This module

- splits a chat prompt at :data:`~torchrl_d2r.vlm.base.INSTRUCTION_SLOT` and checks, per prompt, that
  tokenizing the two halves gives exactly the tokens of the whole (otherwise the caller falls back to the
  plain path, so no score ever changes);
- runs the language model on the prefix once per clip (M-RoPE positions from ``get_rope_index``, passed
  explicitly so the model's mutable ``rope_deltas`` is never read) and keeps its keys/values;
- encodes each distinct frame once with the vision encoder (it attends within one image only, so a frame's
  features, deepstack ones included, are the same in every clip) and hands them to the model through
  ``mm_encoder_outputs``;
- scores suffixes in batches on copies of the cached prefixes, positions starting at the prefix's largest
  position + 1 (P + rope delta), reading the "0"/"1" logits at each row's last real token.

The measured pitfalls (each one a wrong P("1") if missed) are listed in ``docs/performance.md``.
"""
from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from torchrl_d2r.vlm.base import INSTRUCTION_SLOT, BackendStats

__all__ = ["CacheSizes", "DEFAULT_CACHE_MEMORY_GIB", "PrefixScorer", "SplitPrompt", "frame_key", "kv_bytes_per_token",
           "vision_bytes_per_token"]

#: Memory the caches sized from D_sub may take by default (GiB): a 300-clip D_sub of an 8B Qwen3-VL in bf16
#: needs ~16 GiB (300 prefixes of ~380 tokens at 144 KiB per token, and 286 frames at 2 MiB).
DEFAULT_CACHE_MEMORY_GIB = 20.0


def frame_key(image: np.ndarray) -> bytes:
    """A content hash of one frame (shape and bytes)."""
    arr = np.ascontiguousarray(image)
    return hashlib.blake2b(repr(arr.shape).encode() + arr.tobytes(), digest_size=16).digest()


@dataclass(frozen=True)
class SplitPrompt:
    """A chat prompt cut at the instruction: ``prefix`` + ``suffix_template.replace(slot, instruction)``.

    Trailing whitespace before the slot goes into the suffix, so the cut falls where the tokenizer starts
    a new word ("...Instruction:" | " Evaluate ...").
    """

    prefix: str
    suffix_template: str

    @classmethod
    def of(cls, text: str) -> SplitPrompt | None:
        if text.count(INSTRUCTION_SLOT) != 1:
            return None
        head, tail = text.split(INSTRUCTION_SLOT)
        cut = len(head.rstrip())
        return cls(head[:cut], head[cut:] + INSTRUCTION_SLOT + tail)

    def suffix(self, instruction: str) -> str:
        return self.suffix_template.replace(INSTRUCTION_SLOT, instruction)


@dataclass
class _Prefix:
    keys: list[torch.Tensor]  # per layer [1, heads, P, head_dim]
    values: list[torch.Tensor]
    next_position: int  # max M-RoPE position of the prefix + 1

    @property
    def length(self) -> int:
        return self.keys[0].shape[-2]


def _text_config(config):
    return getattr(config, "text_config", None) or config


def kv_bytes_per_token(config, dtype: torch.dtype) -> int:
    """Bytes one prompt token takes in the language model's key/value cache: keys and values of every layer,
    ``2 × layers × kv heads × head dim × dtype size`` (147,456 for Qwen3-VL-8B in bf16).

    Args:
        config: the model's config (``model.config``; its ``text_config`` when it has one).
        dtype: the cache's dtype (the model's).
    """
    text = _text_config(config)
    heads = int(text.num_attention_heads)
    kv_heads = int(getattr(text, "num_key_value_heads", None) or heads)
    head_dim = int(getattr(text, "head_dim", None) or text.hidden_size // heads)
    return 2 * int(text.num_hidden_layers) * kv_heads * head_dim * torch.empty((), dtype=dtype).element_size()


def vision_bytes_per_token(config, dtype: torch.dtype) -> int:
    """Bytes one image token's cached vision-encoder outputs take: the pooled features and one deepstack feature
    per deepstack layer, each ``out_hidden_size`` wide (32 KiB for Qwen3-VL-8B in bf16; 64 tokens per 224 px frame).

    Args:
        config: the model's config (its ``vision_config``).
        dtype: the features' dtype (the model's).
    """
    vision = getattr(config, "vision_config", None)
    width = int(getattr(vision, "out_hidden_size", None) or _text_config(config).hidden_size)
    deep = len(getattr(vision, "deepstack_visual_indexes", None) or ())
    return (1 + deep) * width * torch.empty((), dtype=dtype).element_size()


@dataclass(frozen=True)
class CacheSizes:
    """How :meth:`PrefixScorer.fit` sized the caches for a set of clips.

    Args:
        prefixes: clip prefixes the store keeps.
        frames: frames whose vision outputs the store keeps.
        prefixes_needed: distinct clip prefixes among the clips.
        frames_needed: distinct frames among the clips.
        prefix_bytes: estimated bytes of one cached prefix (the longest clip's).
        frame_bytes: estimated bytes of one cached frame (the largest frame's).
        budget_bytes: the memory budget the sizes were bounded by.
    """

    prefixes: int
    frames: int
    prefixes_needed: int
    frames_needed: int
    prefix_bytes: int
    frame_bytes: int
    budget_bytes: int

    @property
    def bytes(self) -> int:
        """Estimated memory of the two stores once full."""
        return self.prefixes * self.prefix_bytes + self.frames * self.frame_bytes

    @property
    def complete(self) -> bool:
        """Every distinct prefix and frame of the clips fits."""
        return self.prefixes >= self.prefixes_needed and self.frames >= self.frames_needed

    def __str__(self) -> str:
        gib = 2.0**30
        return (f"{self.prefixes}/{self.prefixes_needed} clip prefixes ({self.prefix_bytes / 2**20:.2f} MiB each), "
                f"{self.frames}/{self.frames_needed} frames' vision outputs ({self.frame_bytes / 2**20:.2f} MiB each):"
                f" {self.bytes / gib:.2f} GiB of a {self.budget_bytes / gib:.1f} GiB budget")


class _KeepFirst(dict):
    """A bounded store that keeps the first ``capacity`` entries. Passes over D_sub are cyclic, where an LRU
    cache smaller than the data would evict every entry just before its reuse; keeping the first ones
    gives ``capacity`` hits per pass."""

    def __init__(self, capacity: int) -> None:
        super().__init__()
        self.capacity = capacity

    def put(self, key, value) -> None:
        if len(self) < self.capacity:
            self[key] = value


class PrefixScorer:
    """Scores (clip prefix, instruction suffix) pairs on a Qwen3-VL model with cached prefixes.

    Args:
        model: a loaded ``Qwen3VLForConditionalGeneration`` (``model.model`` is the multimodal body).
        processor: its processor.
        answer_ids: token ids of "0" and "1".
        stats: the backend's counters (prefill tokens, vision images, prefix hits are added here).

    Keyword Args:
        prefix_cache_size: clip prefixes kept across calls (0: a prefix lives for one call only); ``"auto"``: none
            until :meth:`fit` sizes the store for the clips about to be scored.
        vision_cache_size: frames whose vision-encoder outputs are kept across calls (``"auto"``: as above).
        batch_size: suffix rows per forward pass.
    """

    def __init__(self, model, processor, answer_ids: Sequence[int], stats: BackendStats, *,
                 prefix_cache_size: int | Literal["auto"] = 0, vision_cache_size: int | Literal["auto"] = 0,
                 batch_size: int = 8) -> None:
        self.model = model
        self.processor = processor
        self.tokenizer = processor.tokenizer
        self.answer_ids = list(answer_ids)
        self.stats = stats
        self.batch_size = max(1, int(batch_size))
        for name, size in (("prefix_cache_size", prefix_cache_size), ("vision_cache_size", vision_cache_size)):
            if size != "auto" and not (isinstance(size, (int, np.integer)) and size >= 0):
                raise ValueError(f"PrefixScorer: {name} must be an integer >= 0 or 'auto', got {size!r}.")
        self.auto_prefixes = prefix_cache_size == "auto"
        self.auto_frames = vision_cache_size == "auto"
        self.prefixes = _KeepFirst(0 if self.auto_prefixes else int(prefix_cache_size))
        self.vision = _KeepFirst(0 if self.auto_frames else int(vision_cache_size))
        self._boundary_ok: dict[tuple[str, str], bool] = {}
        self._tokens: dict[str, list[int]] = {}

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    # ---- tokenization --------------------------------------------------------------------------------
    def _encode(self, text: str) -> list[int]:
        ids = self._tokens.get(text)
        if ids is None:
            ids = self.tokenizer.encode(text, add_special_tokens=False)
            if len(self._tokens) < 100_000:
                self._tokens[text] = ids
        return ids

    def boundary_ok(self, split: SplitPrompt, instruction: str) -> bool:
        """Whether the prompt's tokens are exactly prefix tokens + suffix tokens for this instruction."""
        key = (split.prefix[-200:], split.suffix(instruction))
        ok = self._boundary_ok.get(key)
        if ok is None:
            whole = self.tokenizer.encode(split.prefix + key[1], add_special_tokens=False)
            ok = whole == self._encode(split.prefix) + self._encode(key[1])
            self._boundary_ok[key] = ok
        return ok

    # ---- sizing the stores ---------------------------------------------------------------------------
    def fit(self, prompts: Sequence[tuple[SplitPrompt, list]], *, budget_bytes: int) -> CacheSizes:
        """Sizes the ``"auto"`` stores for these clip prompts: one prefix per distinct clip prefix and one entry per
        distinct frame, within ``budget_bytes``. Frames come first (for an 8B model a frame is ~27× smaller than a
        prefix, and every prompt scored without a cached prefix still reuses them), prefixes get the rest. Bytes
        are estimated from the model config (:func:`kv_bytes_per_token`, :func:`vision_bytes_per_token`) and the
        token counts of the prompt with the most images; the estimate of a store given an explicit size counts
        against the budget first. A store is never made smaller than what it holds.

        Args:
            prompts: ``(split prompt, images)`` of every clip that will be scored.

        Keyword Args:
            budget_bytes: memory the two stores may take together.
        """
        from PIL import Image

        dtype = next(self.model.parameters()).dtype
        keys = {self.prefix_key(split, images) for split, images in prompts}
        frames = {frame_key(im) for _, images in prompts for im in images}
        prefix_bytes = frame_bytes = 0
        if prompts:
            split, images = max(prompts, key=lambda p: (len(p[1]), len(p[0].prefix)))
            arrays = [np.asarray(im) for im in images]
            inputs = self.processor(text=[split.prefix], images=[[Image.fromarray(a) for a in arrays]] if arrays
                                    else None, return_tensors="pt")
            prefix_bytes = int(inputs["input_ids"].shape[-1]) * kv_bytes_per_token(self.model.config, dtype)
            if arrays:
                merge = int(getattr(getattr(self.model.config, "vision_config", None), "spatial_merge_size", 1) or 1)
                tokens = int(inputs["image_grid_thw"].prod(-1).max()) // merge**2
                frame_bytes = tokens * vision_bytes_per_token(self.model.config, dtype)
        left = int(budget_bytes)
        if not self.auto_frames:
            left -= min(self.vision.capacity, len(frames)) * frame_bytes
        if not self.auto_prefixes:
            left -= min(self.prefixes.capacity, len(keys)) * prefix_bytes
        left = max(left, 0)
        if self.auto_frames:
            fit = len(frames) if frame_bytes == 0 else min(len(frames), left // frame_bytes)
            self.vision.capacity = max(fit, len(self.vision))
            left = max(left - self.vision.capacity * frame_bytes, 0)
        if self.auto_prefixes:
            fit = len(keys) if prefix_bytes == 0 else min(len(keys), left // prefix_bytes)
            self.prefixes.capacity = max(fit, len(self.prefixes))
        return CacheSizes(prefixes=self.prefixes.capacity, frames=self.vision.capacity, prefixes_needed=len(keys),
                          frames_needed=len(frames), prefix_bytes=prefix_bytes, frame_bytes=frame_bytes,
                          budget_bytes=int(budget_bytes))

    # ---- the prefix ----------------------------------------------------------------------------------
    def vision_outputs(self, images: list[np.ndarray], pixel_values: torch.Tensor, grid: torch.Tensor):
        """Per-image vision features for the images of one prompt or of a batch of prompts (``pixel_values`` and
        ``grid`` in the processor's order), each distinct frame encoded once and kept while the store has room."""
        from transformers.models.qwen3_vl.modeling_qwen3_vl import BaseModelOutputWithDeepstackFeatures

        rows = grid.prod(-1).tolist()
        offsets = np.cumsum([0, *rows])
        keys = [frame_key(im) for im in images]
        found = {k: self.vision[k] for k in dict.fromkeys(keys) if k in self.vision}
        todo = [i for i, k in enumerate(keys) if k not in found and keys.index(k) == i]
        if todo:
            pv = torch.cat([pixel_values[offsets[i]:offsets[i + 1]] for i in todo])
            out = self.model.model.get_image_features(pv, grid[todo], return_dict=True)
            self.stats.vision_images += len(todo)
            for n, i in enumerate(todo):
                feats = (out.pooler_output[n], [layer[n] for layer in out.deepstack_features])
                found[keys[i]] = feats
                self.vision.put(keys[i], feats)
        pooled = tuple(found[k][0] for k in keys)
        layers = len(found[keys[0]][1])
        deep = [tuple(found[k][1][layer] for k in keys) for layer in range(layers)]
        return BaseModelOutputWithDeepstackFeatures(pooler_output=pooled, deepstack_features=deep)

    def prefix_key(self, split: SplitPrompt, images: list) -> bytes:
        """The identity of a clip's prefix in the store: the prefix text and every frame's content hash."""
        h = hashlib.blake2b(split.prefix.encode(), digest_size=16)
        for im in images:
            h.update(frame_key(im))
        return h.digest()

    def worth_it(self, key: bytes, n_suffixes: int) -> bool:
        """Whether the prefix path saves work for the clip whose prefix is ``key``: several instructions now, or
        a prefix that is (or will be) kept for later calls. One instruction on a clip never seen again is cheaper
        in one full batched forward (the reward transform's case)."""
        return n_suffixes > 1 or key in self.prefixes or len(self.prefixes) < self.prefixes.capacity

    @torch.inference_mode()
    def prefix(self, split: SplitPrompt, images: list, key: bytes) -> _Prefix:
        """The clip's prefix cache (from the store, or computed once and stored under ``key``,
        :meth:`prefix_key`)."""
        from transformers import DynamicCache

        arrays = [np.asarray(im) for im in images]
        hit = self.prefixes.get(key)
        if hit is not None:
            self.stats.prefix_hits += 1
            return hit
        from PIL import Image

        inputs = self.processor(text=[split.prefix], images=[[Image.fromarray(a) for a in arrays]] if arrays else None,
                                return_tensors="pt").to(self.device)
        body = self.model.model
        kwargs = {}
        if arrays:
            kwargs = dict(mm_encoder_outputs={"image": self.vision_outputs(arrays, inputs["pixel_values"],
                                                                             inputs["image_grid_thw"])},
                          image_grid_thw=inputs["image_grid_thw"])
        token_types = inputs.get("mm_token_type_ids")
        if token_types is None:
            token_types = torch.zeros_like(inputs["input_ids"])
        position_ids, _ = body.get_rope_index(inputs["input_ids"], token_types,
                                              image_grid_thw=inputs.get("image_grid_thw"),
                                              attention_mask=inputs["attention_mask"])
        cache = DynamicCache(config=self.model.config)
        out = body(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"], position_ids=position_ids,
                   cache=cache, use_cache=True, mm_token_type_ids=token_types, **kwargs)
        cache = getattr(out, "cache", None) or getattr(out, "past_key_values", None) or cache
        self.stats.prefill_tokens += int(inputs["input_ids"].shape[-1])
        prefix = _Prefix([layer.keys for layer in cache.layers], [layer.values for layer in cache.layers],
                         int(position_ids.max()) + 1)
        self.prefixes.put(key, prefix)
        return prefix

    # ---- suffixes ------------------------------------------------------------------------------------
    @torch.inference_mode()
    def score_rows(self, rows: Sequence[tuple[_Prefix, str]]) -> list[torch.Tensor]:
        """Next-token logits (float32, full vocabulary) after each (prefix, suffix text) row, in order."""
        out: list[torch.Tensor | None] = [None] * len(rows)
        groups: dict[int, list[int]] = {}
        for i, (prefix, _) in enumerate(rows):
            groups.setdefault(prefix.length, []).append(i)
        for members in groups.values():
            for start in range(0, len(members), self.batch_size):
                chunk = members[start:start + self.batch_size]
                for i, logits in zip(chunk, self._score_chunk([rows[i] for i in chunk])):
                    out[i] = logits
        return out  # type: ignore[return-value]

    def _score_chunk(self, rows: Sequence[tuple[_Prefix, str]]) -> torch.Tensor:
        from transformers import DynamicCache

        device = self.device
        ids = [self._encode(suffix) for _, suffix in rows]
        lengths = torch.tensor([len(x) for x in ids], device=device)
        width = int(lengths.max())
        pad = self.tokenizer.pad_token_id if self.tokenizer.pad_token_id is not None else 0
        suffix = torch.full((len(rows), width), pad, dtype=torch.long, device=device)
        for r, x in enumerate(ids):
            suffix[r, :len(x)] = torch.tensor(x, device=device)
        p_len = rows[0][0].length
        mask = torch.cat([torch.ones(len(rows), p_len, dtype=torch.long, device=device),
                          (torch.arange(width, device=device) < lengths[:, None]).long()], 1)
        starts = torch.tensor([p.next_position for p, _ in rows], device=device)
        positions = (starts[:, None] + torch.arange(width, device=device)).unsqueeze(0).expand(3, -1, -1)
        cache = DynamicCache(config=self.model.config)
        for layer in range(len(rows[0][0].keys)):
            # a fresh tensor per call: suffixes never write into a stored prefix
            cache.update(torch.cat([p.keys[layer] for p, _ in rows]), torch.cat([p.values[layer] for p, _ in rows]),
                         layer)
        hidden = self.model.model(input_ids=suffix, attention_mask=mask, position_ids=positions, cache=cache,
                                  use_cache=True).last_hidden_state
        self.stats.prefill_tokens += int(lengths.sum())
        last = hidden[torch.arange(len(rows), device=device), lengths - 1]
        return self.model.lm_head(last).float()
