"""The in-process transformers backend on the tiny random-weight Qwen3-VL (real architecture)."""
from __future__ import annotations

import dataclasses

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_d2r.vlm import INSTRUCTION_SLOT, Query, SamplingParams, TransformersVLM
from torchrl_d2r.vlm.tiny import RANDOM_WEIGHTS_MARKER

rng = np.random.default_rng(0)


def _frames(n, size=224):
    return tuple(rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(n))


def _query(n_images, text="Instruction: close the box"):
    return Query("You are an expert roboticist.", (*_frames(n_images), text))


def test_tiny_model_is_a_real_qwen3_vl_loaded_through_from_pretrained(tiny_vlm_path):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    model = AutoModelForImageTextToText.from_pretrained(tiny_vlm_path)
    processor = AutoProcessor.from_pretrained(tiny_vlm_path)
    assert type(model).__name__ == "Qwen3VLForConditionalGeneration"
    assert type(processor).__name__ == "Qwen3VLProcessor"
    assert sum(p.numel() for p in model.parameters()) < 1_000_000
    assert "RANDOM WEIGHTS" in (Path(tiny_vlm_path) / RANDOM_WEIGHTS_MARKER).read_text()
    # five 224 px frames become 64 image tokens each, as for Qwen3-VL-8B's processor settings
    text = processor.apply_chat_template(
        [{"role": "user", "content": [{"type": "image"}] * 5 + [{"type": "text", "text": "hi"}]}],
        add_generation_prompt=True, tokenize=False)
    inputs = processor(text=[text], images=[list(_frames(5))], return_tensors="pt")
    assert int((inputs["input_ids"] == model.config.image_token_id).sum()) == 5 * 64


def test_loading_warns_that_weights_are_random(tiny_vlm_path):
    with pytest.warns(UserWarning, match="RANDOM-WEIGHT"):
        vlm = TransformersVLM(tiny_vlm_path, device="cpu")
    assert vlm.random_weights


def test_the_same_seed_builds_the_same_model(tmp_path):
    from torchrl_d2r.vlm import build_tiny_qwen3_vl

    a = build_tiny_qwen3_vl(tmp_path / "a", seed=3)
    b = build_tiny_qwen3_vl(tmp_path / "b", seed=3)
    assert (a / "model.safetensors").read_bytes() == (b / "model.safetensors").read_bytes()


@pytest.mark.slow
def test_tiny_vlm_cli(tmp_path):
    d2r = str(Path(sys.executable).parent / "d2r")
    res = subprocess.run([d2r, "tiny-vlm", "--out", str(tmp_path / "m")], capture_output=True, text=True)
    assert res.returncode == 0 and "RANDOM WEIGHTS" in res.stdout
    assert (tmp_path / "m" / "config.json").is_file()


def test_p1_is_the_answer_position_softmax_over_0_and_1(tiny_vlm):
    """Checked against a direct forward of the model: P("1") = softmax(logit0, logit1)[1], and the
    decision P("1") > 0.5 equals greedy decoding restricted to the two answers."""
    q = _query(5)
    result = tiny_vlm.score([q])[0]
    inputs = tiny_vlm._inputs([q])
    with torch.no_grad():
        logits = tiny_vlm.model(**inputs).logits[0, -1]
    ids = [tiny_vlm.tokenizer.convert_tokens_to_ids(t) for t in "01"]
    want = torch.softmax(logits[ids], -1)[1].item()
    assert result.p1 == pytest.approx(want, abs=1e-6)
    assert result.decision() == bool(logits[ids[1]] > logits[ids[0]])
    assert result.answer == tiny_vlm.tokenizer.decode([int(logits.argmax())])
    # the greedy one-token answer from generate() is the reported answer
    top = int(logits.argmax())
    want_text = "" if top in tiny_vlm.tokenizer.all_special_ids else result.answer
    assert tiny_vlm.generate([q], SamplingParams(max_new_tokens=1))[0] == want_text


def test_the_digits_have_one_spelling_each_in_the_tokenizer(tiny_vlm):
    """The labels are exactly the tokens of "0" and "1" (both backends read those): no other vocabulary entry
    decodes to a digit, and a space before one is a token of its own (Qwen splits digits from the text around
    them), so no second spelling of a label exists to add."""
    tok = tiny_vlm.tokenizer
    vocab = tok.get_vocab()
    for digit, token_id in zip("01", tiny_vlm._answer_ids):
        spellings = [i for t, i in vocab.items() if tok.convert_tokens_to_string([t]).strip() == digit]
        assert spellings == [token_id]
        spaced = tok.encode(" " + digit, add_special_tokens=False)
        assert len(spaced) == 2 and spaced[-1] == token_id
    assert tiny_vlm.label_path == "logits"


def test_batched_equals_one_by_one_with_clips_of_different_lengths(tiny_vlm):
    queries = [_query(n, f"Instruction: task {i} " * (1 + i)) for i, n in enumerate([5, 2, 3, 5, 1])]
    batched = tiny_vlm.score(queries)
    single = [tiny_vlm.score([q])[0] for q in queries]
    for b, s in zip(batched, single):
        assert b.p1 == pytest.approx(s.p1, abs=1e-5)
        assert b.answer == s.answer and b.decision() == s.decision()


def test_save_and_reload_reproduces_scores(tiny_vlm, tiny_vlm_path, tmp_path):
    q = _query(3)
    before = tiny_vlm.score([q])[0].p1
    tiny_vlm.model.save_pretrained(tmp_path / "copy")
    tiny_vlm.processor.save_pretrained(tmp_path / "copy")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        again = TransformersVLM(tmp_path / "copy", device="cpu")
    assert again.score([q])[0].p1 == pytest.approx(before, abs=1e-7)


def test_score_instructions_equals_scoring_each_instruction(tiny_vlm):
    q = Query("sys", (*_frames(5), f"Instruction: {INSTRUCTION_SLOT}\nAnswer 0 or 1."))
    instructions = ["close the box", "push the mug under the machine", "x"]
    many = tiny_vlm.score_instructions(q, instructions)
    each = tiny_vlm.score([q.with_instruction(i) for i in instructions])
    assert [r.p1 for r in many] == pytest.approx([r.p1 for r in each], abs=1e-6)
    with pytest.raises(ValueError, match="must be text holding"):
        Query("sys", (*_frames(1), "no slot")).with_instruction("a")


def test_generate_is_seeded(tiny_vlm):
    q = _query(2)
    s = SamplingParams(max_new_tokens=6, temperature=1.3, top_p=0.97, top_k=50, seed=7)
    first = tiny_vlm.generate([q], s)
    torch.manual_seed(1234)  # the global RNG moved: a seeded request must not depend on it
    assert tiny_vlm.generate([q], s) == first
    others = {tuple(tiny_vlm.generate([q], dataclasses.replace(s, seed=k))) for k in range(8, 14)}
    assert len(others | {tuple(first)}) > 1  # the seed is used: other seeds sample other text
    assert isinstance(tiny_vlm.generate([q, q], SamplingParams(max_new_tokens=3))[1], str)


def test_counters(tiny_vlm):
    before = tiny_vlm.stats.as_dict()
    tiny_vlm.score([_query(1), _query(1)])
    after = tiny_vlm.stats.as_dict()
    assert after["calls"] == before["calls"] + 1
    assert after["queries_scored"] == before["queries_scored"] + 2
    assert after["seconds"] > before["seconds"]


def test_unknown_model_is_a_clear_error_at_construction(tmp_path):
    with pytest.raises(ValueError, match="could not load the model 'no-such-org/no-such-model'"):
        TransformersVLM("no-such-org/no-such-model", device="cpu")
    with pytest.raises(ValueError, match="tiny-vlm"):
        TransformersVLM(tmp_path, device="cpu")


def test_bad_images_are_refused(tiny_vlm):
    with pytest.raises(ValueError, match=r"uint8 \[H, W, 3\]"):
        tiny_vlm.score([Query("s", (np.zeros((8, 8), np.uint8), "t"))])


def test_a_non_digit_greedy_answer_on_the_tiny_model_counts_by_the_rule(tiny_vlm):
    """The tiny model's greedy answer is a random token: a malformed answer. The per-clip record (answer, well
    formed, mass from the full softmax) is checked against a direct forward; the rule then decides its fate."""
    from torchrl_d2r.testing import progress_demos

    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.data import PrefixClipDataset
    from torchrl_d2r.optim import evaluate_instruction

    instruction = "Describe the scene in one long sentence."
    critic = VLMSuccessDetector(tiny_vlm, instruction=instruction, image_size=32)
    d_sub = PrefixClipDataset(progress_demos(1, T=6, size=32, success_from=0.5), camera="cam", num_demos=1)
    clip = d_sub.frames(d_sub.split("optimize")[0])
    result = critic([clip], subsample=False).results[0]
    q = critic.clip_query(clip, instruction, subsample=False)
    with torch.no_grad():
        probs = tiny_vlm.model(**tiny_vlm._inputs([q])).logits[0, -1].float().softmax(-1)
    ids = [tiny_vlm.tokenizer.convert_tokens_to_ids(t) for t in "01"]
    assert result.answer == tiny_vlm.tokenizer.decode([int(probs.argmax())])
    assert result.mass == pytest.approx(float(probs[ids].sum()), rel=1e-4)
    official = evaluate_instruction(critic, d_sub, instruction)
    critic.answer_rule = type(critic.answer_rule)("renormalize")
    renorm = evaluate_instruction(critic, d_sub, instruction)
    bad = np.array([a.strip() not in ("0", "1") for a in official.answers])
    assert bad.any(), "the tiny model answered a digit everywhere: pick another instruction for this test"
    assert (official.malformed == bad).all() and not renorm.malformed.any()
    labels = np.array([c.label for c in official.clips])
    # official: a malformed clip is wrong for its class; renormalize: P("1") > 0.5 decides it
    assert (official.counted_decisions()[bad] == ~labels[bad]).all() and not official.decisions[bad].any()
    assert (renorm.counted_decisions() == (renorm.p_success > 0.5)).all()
    assert official.confusion.fp + official.confusion.fn >= int(bad.sum())


def test_a_missing_model_folder_says_so(tmp_path):
    from torchrl_d2r.vlm import make_backend

    with pytest.raises(FileNotFoundError, match="no such model folder .* does not exist"):
        make_backend(str(tmp_path / "models" / "tiny"))
    with pytest.raises(FileNotFoundError, match="no such model folder"):
        make_backend("./outputs/nope")
    (tmp_path / "file").write_text("x")
    with pytest.raises(FileNotFoundError, match="is a file, not a model folder"):
        make_backend(str(tmp_path / "file"))


def test_the_in_format_tiny_model_answers_digits_that_move_with_the_clip_and_the_instruction(tmp_path):
    """``build_in_format_tiny_model``: under the official rule every critic answer is a digit (0
    malformed); calibrated on a D_sub, P("1") of its calibration instruction falls on both sides of 0.5 over the
    clips, another instruction moves it, and the greedy one-token generation is the digit too. (Its weights are
    random elsewhere: the decisions mean nothing.)"""
    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.critics.tiny_in_format import build_in_format_tiny_model
    from torchrl_d2r.data import PrefixClipDataset
    from torchrl_d2r.testing import progress_demos
    from torchrl_d2r.vlm.tiny import build_tiny_qwen3_vl

    d_sub = PrefixClipDataset(progress_demos(3, size=32), camera="cam", num_demos=3)
    clips = [d_sub.frames(c) for c in d_sub.split("optimize")]
    first = "Is the lid closed in the last frame?"
    info = build_in_format_tiny_model(tmp_path / "m", clips=clips[::4], instruction=first)
    path = info["path"]
    assert info["margin"] > 0 and abs(info["gap_std"] - 1.5) < 0.05  # the spread asked for
    assert "In format" in (path / RANDOM_WEIGHTS_MARKER).read_text()
    vlm = TransformersVLM(path, device="cpu")
    critic = VLMSuccessDetector(vlm, instruction=first, answer_rule="official")
    out = critic(clips)
    assert int(out.malformed.sum()) == 0 and all(r.answer in ("0", "1") for r in out.results)
    p = out.p_success.numpy()
    assert (p > 0.5).any() and (p < 0.5).any()
    other = critic(clips, "Evaluate the behavior of this simulated robot.").p_success.numpy()
    assert np.abs(other - p).mean() > 0.02
    texts = vlm.generate([critic.clip_query(clips[5], first)], SamplingParams(max_new_tokens=1))
    assert texts[0] in ("0", "1")
    # the plain build is unchanged: its random answers are rarely digits
    plain = VLMSuccessDetector(TransformersVLM(build_tiny_qwen3_vl(tmp_path / "plain"), device="cpu"),
                               instruction=first)
    assert int(plain(clips[:6]).malformed.sum()) > 0


def test_a_tiny_model_with_vllms_cpu_head_size_loads_and_scores(tmp_path):
    """``head_dim=64`` (vLLM's CPU attention takes 32, 64, 80, ...): 2 heads, 1 KV head, rotary sections 16/8/8;
    it loads through from_pretrained and scores a clip."""
    from transformers import AutoConfig

    from torchrl_d2r.vlm.tiny import build_tiny_qwen3_vl

    path = build_tiny_qwen3_vl(tmp_path / "m64", head_dim=64)
    text = AutoConfig.from_pretrained(path).text_config
    assert (text.head_dim, text.num_attention_heads, text.num_key_value_heads) == (64, 2, 1)
    assert text.rope_parameters["mrope_section"] == [16, 8, 8]
    result = TransformersVLM(path, device="cpu").score([_query(3)])[0]
    assert 0.0 <= result.p1 <= 1.0
