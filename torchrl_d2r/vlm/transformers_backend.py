"""The in-process backend: any Qwen3-VL checkpoint through transformers (the embedded default)."""
from __future__ import annotations

import warnings
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
import torch

from torchrl_d2r.vlm.base import Query, SamplingParams, ScoreResult, Video, VLMBackend
from torchrl_d2r.vlm.prefix_scoring import DEFAULT_CACHE_MEMORY_GIB, PrefixScorer, SplitPrompt
from torchrl_d2r.vlm.reply_format import (
    MetaReplyFormat,
    asks_for_reply_format,
    query_texts,
    reads_reply_format,
    reply_pools,
)
from torchrl_d2r.vlm.tiny import is_random_weight_model

if TYPE_CHECKING:
    from torchrl_d2r.vlm.prefix_scoring import CacheSizes

__all__ = ["TransformersVLM", "query_messages"]


def query_messages(query: Query) -> tuple[list[dict], list]:
    """A query as chat-template messages plus its images (PIL, in order of appearance). Videos become
    ``{"type": "video"}`` parts (their frames are in ``query.videos``)."""
    from PIL import Image

    content, images = [], []
    for item in query.content:
        if isinstance(item, str):
            content.append({"type": "text", "text": item})
        elif isinstance(item, Video):
            content.append({"type": "video"})
        else:
            arr = np.asarray(item)
            if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[-1] != 3:
                raise ValueError(f"query images must be uint8 [H, W, 3] arrays, got {arr.dtype} {arr.shape}")
            content.append({"type": "image"})
            images.append(Image.fromarray(arr))
    messages = [{"role": "user", "content": content}]
    if query.system:  # an empty system prompt sends none (the chat template's own default applies)
        messages.insert(0, {"role": "system", "content": [{"type": "text", "text": query.system}]})
    return messages, images


class TransformersVLM(VLMBackend):
    """A Qwen3-VL (or any ``AutoModelForImageTextToText`` chat VLM) run in this process.

    Scoring reads the next-token logits at the answer position: P("1") is the softmax over the
    tokens "0" and "1", so ``P("1") > 0.5`` is exactly the greedy choice between the two answers.
    Batches are left-padded; a batched call equals the same queries one by one.

    Args:
        model: a hub id (``"Qwen/Qwen3-VL-8B-Instruct"``) or a local folder.

    Keyword Args:
        device: where the model runs (``"cuda"``, ``"cpu"``, ``"auto"`` = cuda if available).
        dtype: ``torch.bfloat16`` etc.; default float32 on CPU, bfloat16 on GPU.
        batch_size: queries per forward pass.
        attn_implementation: e.g. ``"sdpa"``, ``"flash_attention_2"``.
        shared_prefix: score :meth:`score_instructions` / :meth:`score_clips` by computing each clip's image
            prefix once and the instructions as suffixes on its key/value cache
            (:mod:`~torchrl_d2r.vlm.prefix_scoring`; equal to the plain path up to float rounding). Prompts
            whose tokens would change at the cut are scored on the plain path.
        prefix_cache_size: clip prefixes kept across calls, so the next candidate instruction only runs its
            suffix (memory per clip ≈ prefix tokens × 2 × layers × kv heads × head dim × dtype size, ~56 MB
            for an 8B model in bf16 at 5 frames of 224 px). 0 keeps a prefix for one call only. ``"auto"``
            (default): none until :meth:`fit_caches` sizes the store for the clips about to be scored (the
            optimizer and :func:`~torchrl_d2r.optim.evaluate_instruction` do it for D_sub; the reward transform
            scores each clip once and keeps none).
        vision_cache_size: frames whose vision-encoder outputs are kept across calls (D_sub clips share most
            of their frames); ``"auto"`` (default) as above. Prompts scored without a cached prefix reuse them
            too.
        cache_memory_gib: the memory (GiB) :meth:`fit_caches` may give the two ``"auto"`` stores together
            (default :data:`~torchrl_d2r.vlm.prefix_scoring.DEFAULT_CACHE_MEMORY_GIB`, 20: a 300-clip D_sub of an
            8B model in bf16 needs ~16).

    Raises:
        ValueError: the model cannot be found or loaded (named, with the fix).

    Examples:
        >>> from torchrl_d2r.vlm.tiny import build_tiny_qwen3_vl
        >>> vlm = TransformersVLM(build_tiny_qwen3_vl("/tmp/tiny-vlm"))  # doctest: +SKIP
    """

    label_path = "logits"  # P("1") from the next-token logits of "0" and "1"

    def __init__(
        self,
        model: str | Path,
        *,
        device: str | torch.device = "auto",
        dtype: torch.dtype | None = None,
        batch_size: int = 8,
        attn_implementation: str | None = None,
        shared_prefix: bool = True,
        prefix_cache_size: int | Literal["auto"] = "auto",
        vision_cache_size: int | Literal["auto"] = "auto",
        cache_memory_gib: float | None = None,
    ) -> None:
        super().__init__()
        from transformers import AutoModelForImageTextToText, AutoProcessor

        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        if dtype is None:
            dtype = torch.bfloat16 if self.device.type == "cuda" else torch.float32
        self._name = str(model)
        self.batch_size = int(batch_size)
        kwargs = {"dtype": dtype}
        if attn_implementation:
            kwargs["attn_implementation"] = attn_implementation
        try:
            self.processor = AutoProcessor.from_pretrained(str(model))
            self.model = AutoModelForImageTextToText.from_pretrained(str(model), **kwargs).to(self.device).eval()
        except (OSError, ValueError) as err:
            raise ValueError(
                f"TransformersVLM: could not load the model {str(model)!r}: {err}. Pass a hub id such as "
                "'Qwen/Qwen3-VL-8B-Instruct' (needs hub access or a filled HF cache) or a local folder saved with "
                "save_pretrained (`d2r tiny-vlm --out DIR` builds a tiny test model)."
            ) from err
        self.tokenizer = self.processor.tokenizer
        self.tokenizer.padding_side = "left"
        self._answer_ids = []
        for digit in "01":
            ids = self.tokenizer.encode(digit, add_special_tokens=False)
            if len(ids) != 1:
                raise ValueError(f"TransformersVLM: {digit!r} is not a single token for {self._name}; cannot score.")
            self._answer_ids.append(ids[0])
        self.shared_prefix = bool(shared_prefix)

        self.cache_memory_gib = DEFAULT_CACHE_MEMORY_GIB if cache_memory_gib is None else float(cache_memory_gib)
        if not self.cache_memory_gib >= 0:
            raise ValueError(f"TransformersVLM: cache_memory_gib must be >= 0, got {cache_memory_gib!r}.")
        self._prefix = None
        if self.shared_prefix:
            self._prefix = PrefixScorer(self.model, self.processor, self._answer_ids, self.stats,
                                        prefix_cache_size=prefix_cache_size, vision_cache_size=vision_cache_size,
                                        batch_size=self.batch_size)
        self.random_weights = Path(str(model)).is_dir() and is_random_weight_model(model)
        # a model that cannot write the meta-critic's reply format itself generates in it (vlm/reply_format.py)
        self.reply_format = Path(str(model)).is_dir() and reads_reply_format(model)
        if self.random_weights:
            warnings.warn(
                f"{self._name} is a tiny RANDOM-WEIGHT Qwen3-VL: its scores are meaningless (plumbing only).",
                stacklevel=2,
            )

    @property
    def name(self) -> str:
        return self._name

    def _inputs(self, queries: Sequence[Query]):
        texts, images, videos, metadata = [], [], [], []
        for q in queries:
            messages, imgs = query_messages(q)
            texts.append(self.processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False))
            images.append(imgs)
            for v in q.videos:
                videos.append(np.asarray(v.frames))
                metadata.append({"fps": float(v.fps), "total_num_frames": len(v.frames),
                                 "frames_indices": list(range(len(v.frames)))})
        kwargs = {}
        if videos:  # every frame as given (already the clip the caller chose), with its timestamps
            kwargs = dict(videos=videos, video_metadata=metadata, do_sample_frames=False)
        inputs = self.processor(
            text=texts,
            images=images if any(images) else None,
            padding=True,
            return_tensors="pt",
            **kwargs,
        )
        return inputs.to(self.device)

    def _result(self, logits: torch.Tensor) -> ScoreResult:
        """One row of next-token logits -> P("1") over the two answers, raw probabilities, greedy answer."""
        probs = logits.softmax(-1)
        pair = logits[self._answer_ids].softmax(-1)
        top = int(probs.argmax(-1))
        return ScoreResult(p1=float(pair[1]), p0_raw=float(probs[self._answer_ids[0]]),
                           p1_raw=float(probs[self._answer_ids[1]]), answer=self.tokenizer.decode([top]),
                           answer_p_raw=float(probs[top]))

    def _reuses_frames(self, queries: Sequence[Query]) -> bool:
        """Whether a plain-path batch takes its frames' vision outputs from the vision store (separate images only:
        a video's frames are merged in time, so they are not per-frame features)."""
        return (self._prefix is not None and self._prefix.vision.capacity > 0 and not any(q.videos for q in queries)
                and any(q.images for q in queries))

    @torch.inference_mode()
    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        out: list[ScoreResult] = []
        for start in range(0, len(queries), self.batch_size):
            batch = queries[start:start + self.batch_size]
            inputs = self._inputs(batch)
            self.stats.prefill_tokens += int(inputs["attention_mask"].sum())
            extra = {}
            if self._reuses_frames(batch):
                # a prompt scored in full (its prefix not kept) still takes its frames from the vision store
                images = [np.asarray(im) for q in batch for im in q.images]
                extra["mm_encoder_outputs"] = {"image": self._prefix.vision_outputs(  # counts what it encodes
                    images, inputs.pop("pixel_values"), inputs["image_grid_thw"])}
            else:
                self.stats.vision_images += sum(len(q.images) + sum(len(v.frames) for v in q.videos) for q in batch)
            logits = self.model(**inputs, **extra, logits_to_keep=1).logits[:, -1, :].float()
            out.extend(self._result(row) for row in logits)
        return out

    def fit_caches(self, queries: Sequence[Query]) -> CacheSizes | None:
        """Sizes the ``"auto"`` prefix and vision stores for these clip queries (their slot queries, as
        :meth:`score_clips` gets them): every distinct clip prefix and frame, within ``cache_memory_gib``
        (:meth:`~torchrl_d2r.vlm.prefix_scoring.PrefixScorer.fit`). ``None`` without the shared-prefix path.

        Examples:
            >>> queries = [critic.clip_query(d_sub.frames(c), subsample=False) for c in d_sub]  # doctest: +SKIP
            >>> print(vlm.fit_caches(queries))  # doctest: +SKIP
            299/299 clip prefixes (0.22 MiB each), 286/286 frames' vision outputs (0.05 MiB each): 0.08 GiB of ...
        """
        if self._prefix is None:
            return None
        prompts = []
        for q in queries:
            split = None if q.videos else self._split(q)
            if split is not None:
                prompts.append((split, q.images))
        return self._prefix.fit(prompts, budget_bytes=int(self.cache_memory_gib * 2**30))

    def _split(self, query: Query):
        messages, _ = query_messages(query)
        return SplitPrompt.of(self.processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False))

    def _plan(self, query: Query, n_suffixes: int):
        """``(split, prefix key)`` if the shared-prefix path pays for this clip, else ``None`` (plain path)."""
        if self._prefix is None or query.videos:  # videos: the plain path
            return None
        split = self._split(query)
        if split is None:
            return None
        key = self._prefix.prefix_key(split, query.images)
        return (split, key) if self._prefix.worth_it(key, n_suffixes) else None

    def _score_pairs(self, pairs: Sequence[tuple[Query, str]]) -> list[ScoreResult]:
        """(slot query, instruction) pairs: the shared-prefix path where the cut is exact, else plain."""
        counts = Counter(id(query) for query, _ in pairs)
        plans: dict[int, tuple | None] = {}
        for query, _ in pairs:  # each distinct query planned once, before any prefix of this call is stored
            if id(query) not in plans:
                plans[id(query)] = self._plan(query, counts[id(query)])
        results: list[ScoreResult | None] = [None] * len(pairs)
        rows, row_index, plain = [], [], []
        prefixes: dict[int, object] = {}
        for i, (query, instruction) in enumerate(pairs):
            plan = plans[id(query)]
            if plan is not None and self._prefix.boundary_ok(plan[0], instruction):
                if id(query) not in prefixes:
                    prefixes[id(query)] = self._prefix.prefix(plan[0], query.images, plan[1])
                rows.append((prefixes[id(query)], plan[0].suffix(instruction)))
                row_index.append(i)
            else:
                plain.append(i)
        if rows:
            for i, logits in zip(row_index, self._prefix.score_rows(rows)):
                results[i] = self._result(logits)
        if plain:
            for i, r in zip(plain, self._score([pairs[i][0].with_instruction(pairs[i][1]) for i in plain])):
                results[i] = r
        return results  # type: ignore[return-value]

    def _score_instructions(self, query: Query, instructions: Sequence[str]) -> list[ScoreResult]:
        query.with_instruction("")  # validates the slot
        return self._score_pairs([(query, i) for i in instructions])

    def _score_clips(self, queries: Sequence[Query], instruction: str) -> list[ScoreResult]:
        for q in queries:
            q.with_instruction("")
        return self._score_pairs([(q, instruction) for q in queries])

    @torch.inference_mode()
    def _generate(self, queries: Sequence[Query], sampling: SamplingParams) -> list[str]:
        out: list[str] = []
        greedy = sampling.temperature <= 0
        kwargs = dict(max_new_tokens=sampling.max_new_tokens, do_sample=not greedy)
        if not greedy:
            kwargs.update(temperature=sampling.temperature, top_p=sampling.top_p, top_k=sampling.top_k)
        generator_state = None
        if sampling.seed is not None:
            generator_state = torch.random.get_rng_state()
            torch.manual_seed(sampling.seed)
        # constrained replies are one query per call: each row's sentences come from its own prompt
        constrained = self.reply_format and any(asks_for_reply_format(q) for q in queries)
        step = 1 if constrained else self.batch_size
        try:
            for start in range(0, len(queries), step):
                inputs = self._inputs(queries[start:start + step])
                kwargs.pop("logits_processor", None)
                if constrained and asks_for_reply_format(queries[start]):
                    kwargs["logits_processor"] = [self._reply_format(queries[start], inputs, sampling)]
                ids = self.model.generate(**inputs, **kwargs)
                new = ids[:, inputs["input_ids"].shape[1]:]
                pad = self.tokenizer.pad_token_id
                self.stats.tokens_generated += int((new != pad).sum()) if pad is not None else new.numel()
                out.extend(self.tokenizer.batch_decode(new, skip_special_tokens=True))
        finally:
            if generator_state is not None:
                torch.random.set_rng_state(generator_state)
        return out

    def _reply_format(self, query: Query, inputs, sampling: SamplingParams) -> MetaReplyFormat:
        eos = self.model.generation_config.eos_token_id
        return MetaReplyFormat(self.tokenizer, *reply_pools(query_texts(query)),
                               prompt_length=inputs["input_ids"].shape[1], max_new_tokens=sampling.max_new_tokens,
                               eos_token_id=eos[0] if isinstance(eos, (list, tuple)) else eos)

    def close(self) -> None:
        self.model = None
