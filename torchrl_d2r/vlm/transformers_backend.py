"""The in-process backend: any Qwen3-VL checkpoint through transformers (the embedded default)."""
from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from torchrl_d2r.vlm.base import Query, SamplingParams, ScoreResult, VLMBackend
from torchrl_d2r.vlm.tiny import is_random_weight_model

__all__ = ["TransformersVLM", "query_messages"]


def query_messages(query: Query) -> tuple[list[dict], list]:
    """A query as chat-template messages plus its images (PIL, in order of appearance)."""
    from PIL import Image

    content, images = [], []
    for item in query.content:
        if isinstance(item, str):
            content.append({"type": "text", "text": item})
        else:
            arr = np.asarray(item)
            if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[-1] != 3:
                raise ValueError(f"query images must be uint8 [H, W, 3] arrays, got {arr.dtype} {arr.shape}")
            content.append({"type": "image"})
            images.append(Image.fromarray(arr))
    messages = [
        {"role": "system", "content": [{"type": "text", "text": query.system}]},
        {"role": "user", "content": content},
    ]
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

    Raises:
        ValueError: the model cannot be found or loaded (named, with the fix).

    Examples:
        >>> from torchrl_d2r.vlm.tiny import build_tiny_qwen3_vl
        >>> vlm = TransformersVLM(build_tiny_qwen3_vl("/tmp/tiny-vlm"))  # doctest: +SKIP
    """

    def __init__(
        self,
        model: str | Path,
        *,
        device: str | torch.device = "auto",
        dtype: torch.dtype | None = None,
        batch_size: int = 8,
        attn_implementation: str | None = None,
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
        self.random_weights = Path(str(model)).is_dir() and is_random_weight_model(model)
        if self.random_weights:
            warnings.warn(
                f"{self._name} is a tiny RANDOM-WEIGHT Qwen3-VL: its scores are meaningless (plumbing only).",
                stacklevel=2,
            )

    @property
    def name(self) -> str:
        return self._name

    def _inputs(self, queries: Sequence[Query]):
        texts, images = [], []
        for q in queries:
            messages, imgs = query_messages(q)
            texts.append(self.processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False))
            images.append(imgs)
        has_images = any(images)
        inputs = self.processor(
            text=texts,
            images=images if has_images else None,
            padding=True,
            return_tensors="pt",
        )
        return inputs.to(self.device)

    @torch.inference_mode()
    def _score(self, queries: Sequence[Query]) -> list[ScoreResult]:
        out: list[ScoreResult] = []
        for start in range(0, len(queries), self.batch_size):
            batch = queries[start:start + self.batch_size]
            logits = self.model(**self._inputs(batch), logits_to_keep=1).logits[:, -1, :].float()
            probs = logits.softmax(-1)
            pair = logits[:, self._answer_ids].softmax(-1)
            top = probs.argmax(-1)
            for i in range(len(batch)):
                out.append(
                    ScoreResult(
                        p1=float(pair[i, 1]),
                        p0_raw=float(probs[i, self._answer_ids[0]]),
                        p1_raw=float(probs[i, self._answer_ids[1]]),
                        answer=self.tokenizer.decode([int(top[i])]),
                        answer_p_raw=float(probs[i, top[i]]),
                    )
                )
        return out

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
        try:
            for start in range(0, len(queries), self.batch_size):
                inputs = self._inputs(queries[start:start + self.batch_size])
                ids = self.model.generate(**inputs, **kwargs)
                new = ids[:, inputs["input_ids"].shape[1]:]
                pad = self.tokenizer.pad_token_id
                self.stats.tokens_generated += int((new != pad).sum()) if pad is not None else new.numel()
                out.extend(self.tokenizer.batch_decode(new, skip_special_tokens=True))
        finally:
            if generator_state is not None:
                torch.random.set_rng_state(generator_state)
        return out

    def close(self) -> None:
        self.model = None
