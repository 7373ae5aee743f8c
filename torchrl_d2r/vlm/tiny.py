"""A tiny, random-weight Qwen3-VL built offline: the real architecture, processor and chat template.

No VLM weights can be downloaded on machines without hub access, yet every VLM code path must run
for real. This builds a ~0.3 M-parameter :class:`~transformers.Qwen3VLForConditionalGeneration`
(2 text layers, hidden size 64; 2 vision layers), a byte-level BPE tokenizer with Qwen's special
tokens, Qwen3-VL's image/video processors at the real checkpoint's settings, and a Qwen-VL chat
template, and saves them into a folder that ``AutoModelForImageTextToText.from_pretrained`` /
``AutoProcessor.from_pretrained`` load exactly as they load ``Qwen/Qwen3-VL-8B-Instruct``.

Its weights are random: its answers mean nothing. The folder says so in ``RANDOM_WEIGHTS.md``, and
the backends print a warning when they load it.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["build_tiny_qwen3_vl", "is_random_weight_model", "RANDOM_WEIGHTS_MARKER"]


RANDOM_WEIGHTS_MARKER = "RANDOM_WEIGHTS.md"

SPECIAL_TOKENS = [
    "<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|object_ref_start|>", "<|object_ref_end|>",
    "<|box_start|>", "<|box_end|>", "<|quad_start|>", "<|quad_end|>", "<|vision_start|>",
    "<|vision_end|>", "<|vision_pad|>", "<|image_pad|>", "<|video_pad|>",
]

# The Qwen-VL chat template (system turn, user content with image/video/text items, assistant turn),
# reduced to what a single-turn multimodal prompt needs. Images render as
# <|vision_start|><|image_pad|><|vision_end|>, which the processor expands to the image's tokens.
CHAT_TEMPLATE = (
    "{%- for message in messages -%}"
    "{{- '<|im_start|>' + message['role'] + '\\n' -}}"
    "{%- if message['content'] is string -%}{{- message['content'] -}}"
    "{%- else -%}{%- for item in message['content'] -%}"
    "{%- if item['type'] == 'image' or 'image' in item -%}{{- '<|vision_start|><|image_pad|><|vision_end|>' -}}"
    "{%- elif item['type'] == 'video' or 'video' in item -%}{{- '<|vision_start|><|video_pad|><|vision_end|>' -}}"
    "{%- elif item['type'] == 'text' -%}{{- item['text'] -}}{%- endif -%}"
    "{%- endfor -%}{%- endif -%}"
    "{{- '<|im_end|>\\n' -}}"
    "{%- endfor -%}"
    "{%- if add_generation_prompt -%}{{- '<|im_start|>assistant\\n' -}}{%- endif -%}"
)

# Text the tokenizer's merges are learned from: the prompts this project sends, so that they
# tokenize into realistic, multi-character pieces.
_CORPUS = [
    "You are an expert roboticist tasked to decide whether a simulated robot has completed a given task "
    "using a short video and a task instruction.",
    "Output format: Return a single character with no extra text: \"1\" if the task is completed in this "
    "frame; \"0\" otherwise. Do not explain your answer.",
    "Here is a sequence of frames showing a robot policy attempting to solve a task. I need your help "
    "determining whether the policy is successful.",
    "Instruction: Evaluate the behavior of this simulated robot. The robot was instructed with the task: "
    "grasp the cover and close the box with it. pick up a nut and place it onto a peg. push a mug under a "
    "coffee machine. grasp a stick and pull a box with the stick. The robot must place the can into its "
    "corresponding container. Reasoning: Final Instruction: True Positive Rate False Negative Rate",
    "Output EXACTLY a single character, either 0 or 1, to denote task completion. Use 1 if the task is "
    "completed; 0 otherwise. Use no other symbols or formatting.",
]


def _tokenizer(vocab_size: int):
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    # Qwen splits digits one by one, so "0" and "1" are single tokens as in the real tokenizer.
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [pre_tokenizers.Digits(individual_digits=True), pre_tokenizers.ByteLevel(add_prefix_space=False)]
    )
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=SPECIAL_TOKENS,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(_CORPUS * 4, trainer=trainer)
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok,
        bos_token=None,
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
        padding_side="left",
        model_max_length=32768,
    )
    fast.chat_template = CHAT_TEMPLATE
    return fast


def build_tiny_qwen3_vl(out: str | Path, *, seed: int = 0, vocab_size: int = 600, head_dim: int = 16) -> Path:
    """Builds the tiny random-weight Qwen3-VL into ``out`` (created if needed) and returns it.

    Args:
        out: the model folder.

    Keyword Args:
        seed: seeds the random weights; the same seed gives the same model.
        vocab_size: BPE vocabulary size (special tokens included).
        head_dim: attention head size (16; vLLM's CPU attention takes 32, 64, 80, ...: use 64 to serve it there).

    A model whose critic answers are always "0" or "1": :func:`~torchrl_d2r.vlm.in_format.make_answers_in_format`
    on the folder afterwards (:func:`torchrl_d2r.critics.tiny_in_format.build_in_format_tiny_model` does both,
    with the critic's prompts).

    Examples:
        >>> from transformers import AutoModelForImageTextToText, AutoProcessor
        >>> path = build_tiny_qwen3_vl("/tmp/tiny-qwen3-vl")  # doctest: +SKIP
        >>> model = AutoModelForImageTextToText.from_pretrained(path)  # doctest: +SKIP
    """
    import torch
    from transformers import (
        Qwen2VLImageProcessor,
        Qwen3VLConfig,
        Qwen3VLForConditionalGeneration,
        Qwen3VLProcessor,
        Qwen3VLVideoProcessor,
    )

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tokenizer = _tokenizer(vocab_size)
    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in SPECIAL_TOKENS}
    for digit in "01":
        if len(tokenizer.encode(digit, add_special_tokens=False)) != 1:
            raise RuntimeError(f"build_tiny_qwen3_vl: {digit!r} is not a single token")
    config = Qwen3VLConfig(
        text_config=dict(
            vocab_size=len(tokenizer),
            hidden_size=64,
            intermediate_size=128,
            num_hidden_layers=2,
            # head_dim 16: 4 heads (2 KV); 32 or 64 (vLLM's CPU attention): 2 heads (1 KV), as vLLM was run here
            num_attention_heads=4 if head_dim == 16 else 2,
            num_key_value_heads=2 if head_dim == 16 else 1,
            head_dim=head_dim,
            max_position_embeddings=32768,
            # the rotary sections (temporal, height, width) split head_dim / 2 as Qwen3-VL-8B's 24/20/20 of 64
            rope_parameters={"rope_type": "default", "rope_theta": 5_000_000.0,
                             "mrope_section": [head_dim // 4, head_dim // 8, head_dim // 8],
                             "mrope_interleaved": True},
            pad_token_id=ids["<|endoftext|>"],
        ),
        vision_config=dict(
            depth=2,
            hidden_size=32,
            intermediate_size=64,
            num_heads=2,
            out_hidden_size=64,
            patch_size=16,
            spatial_merge_size=2,
            temporal_patch_size=2,
            num_position_embeddings=2304,
            deepstack_visual_indexes=[0, 1],
        ),
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
    )
    torch.manual_seed(seed)
    model = Qwen3VLForConditionalGeneration(config).eval()
    model.generation_config.eos_token_id = ids["<|im_end|>"]
    model.generation_config.pad_token_id = ids["<|endoftext|>"]
    model.save_pretrained(out)
    # Qwen3-VL-8B-Instruct's preprocessing: 16 px patches merged 2x2, images scaled to >= 256^2 px.
    patches = dict(patch_size=16, temporal_patch_size=2, merge_size=2, image_mean=[0.5] * 3, image_std=[0.5] * 3)
    image_processor = Qwen2VLImageProcessor(size={"shortest_edge": 65536, "longest_edge": 16777216}, **patches)
    video_processor = Qwen3VLVideoProcessor(size={"shortest_edge": 4096, "longest_edge": 25165824}, **patches)
    processor = Qwen3VLProcessor(image_processor=image_processor, tokenizer=tokenizer,
                                 video_processor=video_processor, chat_template=CHAT_TEMPLATE)
    processor.save_pretrained(out)
    (out / RANDOM_WEIGHTS_MARKER).write_text(
        "# Tiny random-weight Qwen3-VL\n\n"

        "Built offline by `torchrl_d2r.vlm.tiny.build_tiny_qwen3_vl` for tests and smoke runs. It has the real "
        "Qwen3-VL architecture, processor and chat template, but RANDOM WEIGHTS: its answers are meaningless. "
        "Use `Qwen/Qwen3-VL-8B-Instruct` (or a vLLM server) for real rewards.\n"
    )
    return out


def is_random_weight_model(path: str | Path) -> bool:
    """Whether ``path`` is a folder made by :func:`build_tiny_qwen3_vl`."""
    return (Path(path) / RANDOM_WEIGHTS_MARKER).is_file()
