"""Baseline reward models and VLM-SD ablations behind the critic interface (GVL, RoboReward, ICL, Descr.)."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from torchrl_d2r.critics import VLMSuccessDetector, parse_final_binary, subsample_indices
from torchrl_d2r.critics.gvl import GVL_SYSTEM_PROMPT, GVLRewardModel, parse_gvl_answer
from torchrl_d2r.critics.icl import ICLSuccessDetector
from torchrl_d2r.critics.registry import REWARD_MODELS, make_reward_model
from torchrl_d2r.critics.roboreward import ROBOREWARD_PROMPT, RoboRewardModel, parse_roboreward_answer
from torchrl_d2r.optim.reward_model_report import roc_auc
from torchrl_d2r.testing import LastFrameBrightnessBackend, ScriptedTextBackend
from torchrl_d2r.vlm import Video

rng = np.random.default_rng(0)


def _clip(n, size=32, value=None):
    if value is not None:
        return np.full((n, size, size, 3), value, np.uint8)
    return rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def _ramp(n, size=16):
    """A clip whose frame i has brightness 5 * i (so each frame is identifiable: ``frame_id``)."""
    return np.stack([np.full((size, size, 3), 5 * i, np.uint8) for i in range(n)])


def frame_id(image):
    return int(round(float(np.asarray(image).mean()) / 5))


# ---- prompts against the paper's supplementary text ------------------------------------------------------

def test_prompts_are_the_papers():
    assert GVL_SYSTEM_PROMPT.startswith("You are an expert roboticist tasked with predicting task completion "
                                        "percentages.")
    assert "Frames may be presented in random order. Do not assume any temporal ordering." in GVL_SYSTEM_PROMPT
    assert GVL_SYSTEM_PROMPT.endswith(
        '"Frame {i}: Task Completion Percentages:{}%"\nDo not include any additional text.')
    text = ROBOREWARD_PROMPT.format(instruction="close the box")
    assert text.startswith("Given the task, assign a discrete progress score reward (1,2,3,4,5) for the robot in the "
                           "video in the format: ANSWER: <score>")
    assert "4 - Near Completion: Final state is correct in region and intent but misses a single minor requirement." \
        in text and text.endswith("Task: close the box")
    icl = ICLSuccessDetector(ScriptedTextBackend(["x"]), _clip(30), instruction="close the box")
    assert icl.system_prompt.startswith("You are an expert roboticist tasked to decide whether a simulated robot has "
                                        "completed a given task using two short videos and a task instruction.")
    q = icl.clip_query(_clip(7), "close the box")
    assert q.content[0].startswith("Here are two short videos related to a robot task.")
    assert q.content[-1].startswith("Task description: close the box.\n\nUsing the demonstration video as a "
                                    "reference for what constitutes success")


# ---- ICL: demo frames then the clip's, binary from the logits --------------------------------------------

def test_icl_shows_ten_demo_frames_then_five_clip_frames():
    demo = _ramp(21)
    backend = LastFrameBrightnessBackend()
    icl = ICLSuccessDetector(backend, demo, instruction="close the box", image_size=16)
    clip = _ramp(9)[::-1].copy()  # brightness falls: the last frame is the darkest
    out = icl([clip])
    (query,) = backend.queries
    images = query.images
    assert len(images) == 15
    assert [frame_id(im) for im in images[:10]] == list(subsample_indices(21, 10))  # the demo, subsampled
    assert frame_id(images[-1]) == 0  # the clip's last frame ends the message's images
    assert out.p_success[0] == pytest.approx(0.0) and not out.decision[0]


# ---- GVL --------------------------------------------------------------------------------------------------

def test_gvl_parsing_real_looking_and_broken_answers():
    good = "Frame 1: Task Completion Percentages: 10%\nFrame 2: Task Completion Percentages:55%\n" \
           "Frame 3: Task Completion Percentages: 100%\nFrame 4: Task Completion Percentages: 0%\n" \
           "Frame 5: Task Completion Percentages: 72.5%"
    assert parse_gvl_answer(good, 5) == {1: 10.0, 2: 55.0, 3: 100.0, 4: 0.0, 5: 72.5}
    assert parse_gvl_answer("frame 2: task completion percentage 140%", 5) == {2: 100.0}  # clipped, lenient case
    assert parse_gvl_answer("Frame 7: Task Completion Percentages: 50%", 5) == {}  # no such frame
    assert parse_gvl_answer("I cannot tell.", 5) == {} and parse_gvl_answer(None, 5) == {}


def test_gvl_reward_is_the_final_frames_percentage_through_the_shuffle():
    answer = "\n".join(f"Frame {i}: Task Completion Percentages: {10 * i}%" for i in range(1, 6))
    backend = ScriptedTextBackend([answer, "no numbers at all"])
    gvl = GVLRewardModel(backend, _ramp(30), instruction="close the box", image_size=16, seed=3)
    queries, finals = gvl.queries([_ramp(12)], "close the box")
    gvl._calls = 0  # the same shuffle again for the call below
    out = gvl([_ramp(12), _ramp(12)])
    final_pos, n = finals[0]
    assert n == 5 and out.scored.tolist() == [True, False]
    assert out.p_success[0].item() == pytest.approx(final_pos * 10 / 100)
    assert out.reward[0].item() == pytest.approx(final_pos / 10) and out.reward[1].item() == 0.0
    assert backend.stats.malformed == 1 and "no completion percentage" in out.results[1].error
    # the query: 10 demo frames with their completions, the episode's first frame, 5 shuffled clip frames
    q = backend.queries[0]
    assert q.system == GVL_SYSTEM_PROMPT and len(q.images) == 16
    pct = [c for c in q.content if isinstance(c, str) and c.startswith("Task completion:")]
    assert sorted(int(c.split()[-1][:-1]) for c in pct) == [round(100 * j / 29) for j in subsample_indices(30, 10)]
    assert frame_id(q.images[10]) == 0  # "Initial frame of this episode": the clip's first frame
    shown = [frame_id(im) for im in q.images[11:]]
    assert sorted(shown) == [0, 3, 6, 8, 11] and shown[final_pos - 1] == 11
    # seeded: a new model with the same seed shuffles the same way
    again = GVLRewardModel(ScriptedTextBackend([answer]), _ramp(30), instruction="x", image_size=16, seed=3)
    assert again.queries([_ramp(12)], "close the box")[1] == finals


# ---- RoboReward -------------------------------------------------------------------------------------------

def test_roboreward_parsing():
    assert parse_roboreward_answer("ANSWER: 5") == 5
    assert parse_roboreward_answer("The lid is on. ANSWER:3") == 3
    assert parse_roboreward_answer("answer: **4**") == 4
    assert parse_roboreward_answer("ANSWER: 4 ... ANSWER: 2") == 2  # the last one
    for bad in ("ANSWER: 0", "ANSWER: 6", "4", "", None):
        assert parse_roboreward_answer(bad) is None


@pytest.mark.parametrize("mode, rewards", [("raw", [5.0, 3.0, 0.0]), ("normalized", [1.0, 0.5, 0.0]),
                                           ("binary", [1.0, 0.0, 0.0])])
def test_roboreward_modes_on_the_full_video(mode, rewards):
    backend = ScriptedTextBackend(["ANSWER: 5", "ANSWER: 3", "I think it is fine"])
    model = RoboRewardModel(backend, instruction="close the box", mode=mode, image_size=16)
    out = model([_clip(37), _clip(2), _clip(1)])
    assert out.reward.tolist() == rewards
    assert out.decision.tolist() == [True, False, False] and out.scored.tolist() == [True, True, False]
    assert out.p_success[:2].tolist() == [1.0, 0.5] and backend.stats.malformed == 1
    video = backend.queries[0].videos[0]
    assert isinstance(video, Video) and len(video.frames) == 37  # every frame: not subsampled
    assert len(backend.queries[2].videos[0].frames) == 2  # a single frame is paired for the video patch
    assert backend.queries[0].content[-1] == ROBOREWARD_PROMPT.format(instruction="close the box")
    assert model.reward_range == ((1.0, 5.0) if mode == "raw" else (0.0, 1.0))
    assert model.num_frames is None


# ---- VLM-SD ablations ----------------------------------------------------------------------------------

def test_full_video_and_final_frame_ablations_send_the_frames_they_say():
    backend = LastFrameBrightnessBackend()
    clip = _ramp(13)
    for frames, expected in ((None, 13), (1, 1), (5, 5)):
        VLMSuccessDetector(backend, instruction="x", num_frames=frames, image_size=16)([clip])
        assert len(backend.queries[-1].images) == expected
        assert frame_id(backend.queries[-1].images[-1]) == 12  # always ends on the last frame


def test_descr_ablation_reads_the_final_answer_and_never_silently_scores_a_ramble():
    backend = ScriptedTextBackend(["The box is closed.\nAnswer: 1", "The lid is still up.\n0", "I am not sure."])
    critic = VLMSuccessDetector(backend, instruction="close the box", reasoning=True, image_size=16)
    out = critic([_clip(5), _clip(5), _clip(5)])
    assert out.decision.tolist() == [True, False, False] and out.scored.tolist() == [True, True, False]
    assert backend.stats.malformed == 1
    q = backend.queries[0]
    assert "Do not explain your answer." not in q.system and "explain your reasoning" in q.system
    assert q.content[-1].endswith("0 otherwise.") and "First describe what happens" in q.content[-1]
    assert parse_final_binary("**Answer:** 0") == 0 and parse_final_binary("it is 1 maybe") is None


def test_registry_names_every_model_and_rejects_unknown_ones():
    backend = ScriptedTextBackend(["ANSWER: 4"])
    for name in REWARD_MODELS:
        if name == "roboclip":  # tests/test_roboclip.py builds it from checkpoint files
            with pytest.raises(ValueError, match="s3d_files"):
                make_reward_model(name, None, instruction="x", demo=_clip(12))
            continue
        if name == "topreward":  # it reads log-likelihoods in process: tests/test_topreward.py, on the tiny model
            with pytest.raises(ValueError, match="in this process"):
                make_reward_model(name, backend, instruction="x")
            continue
        model = make_reward_model(name, backend, instruction="x", demo=_clip(12))
        assert callable(model) and model.instruction == "x"
    with pytest.raises(ValueError, match="needs a demonstration"):
        make_reward_model("gvl", backend, instruction="x")
    with pytest.raises(ValueError, match="unknown reward model"):
        make_reward_model("clip-score", backend)


def test_roc_auc_by_ranks():
    assert roc_auc([0.9, 0.8, 0.1, 0.2], [1, 1, 0, 0]) == 1.0
    assert roc_auc([0.1, 0.2, 0.9, 0.8], [1, 1, 0, 0]) == 0.0
    assert roc_auc([0.5, 0.5], [1, 0]) == 0.5
    assert np.isnan(roc_auc([0.5, 0.6], [1, 1]))


# ---- in the reward transform and on the tiny real-architecture model --------------------------------------

def test_a_continuous_reward_model_in_the_reward_transform():
    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from torchrl_d2r.envs import make_env
    from torchrl_d2r.transforms import VLMRewardTransform

    answer = "\n".join(f"Frame {i}: Task Completion Percentages: 40%" for i in range(1, 6))
    gvl = GVLRewardModel(ScriptedTextBackend([answer]), _ramp(30, 32), instruction="push the mug", image_size=32)
    env = TransformedEnv(make_env("metaworld/coffee-push", critic_pixels=True, critic_size=32, max_steps=4, seed=0),
                         VLMRewardTransform(gvl))
    check_env_specs(env)
    td = env.rollout(4)
    assert td["next", "reward"].squeeze(-1).tolist() == pytest.approx([0, 0, 0, 0.4])
    assert not td["next", "vlm_success"].any()  # 0.4 is below the 0.5 threshold
    raw = TransformedEnv(make_env("metaworld/coffee-push", critic_pixels=True, critic_size=32, max_steps=4, seed=0),
                         VLMRewardTransform(RoboRewardModel(ScriptedTextBackend(["ANSWER: 5"]), instruction="push",
                                                            mode="raw", image_size=32)))
    assert raw.full_reward_spec["reward"].space.high.item() == 5.0
    assert raw.rollout(4)["next", "reward"][-1].item() == 5.0
    env.close()
    raw.close()


def test_baselines_run_on_the_tiny_model(tiny_vlm_path):
    from torchrl_d2r.vlm import TransformersVLM

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vlm = TransformersVLM(tiny_vlm_path, device="cpu")
    demo, clip = _clip(20, 64), _clip(9, 64)
    icl = ICLSuccessDetector(vlm, demo, instruction="close the box", image_size=64)
    out = icl([clip, clip])
    assert bool(out.scored.all()) and 0 < out.p_success[0] < 1
    # equal to the plain full prompt (the shared-prefix path is exact)
    plain = vlm.score([icl.clip_query(clip, "close the box")])[0].p1
    assert out.p_success[0].item() == pytest.approx(plain, abs=1e-5)
    for model in (GVLRewardModel(vlm, demo, instruction="close the box", image_size=64, max_new_tokens=8),
                  RoboRewardModel(vlm, instruction="close the box", image_size=64, max_new_tokens=8),
                  VLMSuccessDetector(vlm, instruction="close the box", reasoning=True, reasoning_tokens=8,
                                     image_size=64)):
        before = vlm.stats.generated
        got = model([clip])
        assert vlm.stats.generated == before + 1 and isinstance(got.results[0].answer, str)
        # a random model's text is almost never well-formed: then it is malformed and counted, never a silent 0
        assert bool(got.scored[0]) or (np.isnan(got.p_success[0].item()) and got.results[0].error
                                       and bool(got.malformed[0]) and bool(got.answered[0]))
    assert vlm.stats.vision_images > 0


@pytest.mark.slow
def test_evaluate_reward_models_cli(demo_dataset, tiny_vlm_path, tmp_path, capsys):
    from torchrl_d2r.cli import main

    out = tmp_path / "models.json"
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--num-demos", "1",
                 "--num-test", "0", "--clip-stride", "25", "--reward-model", "vlm-sd", "--reward-model",
                 "vlm-sd-final-frame", "--reward-model", "icl", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert [r["name"].split(" (")[0] for r in report["reports"]] == ["VLM-SD", "VLM-SD", "ICL VLM-SD"]
    for r in report["reports"]:
        c = r["confusion"]
        assert c["positives"] + c["negatives"] == 4 and r["split"] == "optimize[::25]"
    assert "AUC" in capsys.readouterr().out
    # VLM-SD on the demo's frames 0..t equals scoring D_sub's cut clips
    assert report["reports"][0]["confusion"] == _dsub_confusion(demo_dataset, tiny_vlm_path, report["instruction"])


def _dsub_confusion(demo_dataset, tiny_vlm_path, instruction):
    from torchrl_d2r.data import PrefixClipDataset, read_demo_episodes
    from torchrl_d2r.optim.objective import Confusion
    from torchrl_d2r.vlm import TransformersVLM

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        critic = VLMSuccessDetector(TransformersVLM(tiny_vlm_path, device="cpu"), instruction=instruction)
    d_sub = PrefixClipDataset(read_demo_episodes(demo_dataset, cameras=["corner2"], episodes=[0]), camera="corner2",
                              num_demos=1, num_test=0)
    clips = d_sub.split("optimize")[::25]
    out = critic([d_sub.frames(c) for c in clips], subsample=False)
    # the official rule (the default): a malformed answer is wrong for its class
    return Confusion.from_decisions(out.decision.numpy(), [c.label for c in clips],
                                    errors=out.malformed.numpy()).as_dict()


def test_recipe_reward_env_builds_the_named_reward_model(demo_dataset, tiny_vlm_path):
    from omegaconf import OmegaConf

    from torchrl_d2r.rl.reward_sources import make_reward_env

    for name, cls in (("icl", ICLSuccessDetector), ("gvl", GVLRewardModel), ("vlm-sd-final-frame", VLMSuccessDetector)):
        reward = OmegaConf.create({"source": "vlm", "critic": str(tiny_vlm_path), "model": name})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = make_reward_env("metaworld/coffee-push", reward, max_steps=4, demos=demo_dataset)
        critic = env.transform[0].critic
        assert type(critic) is cls
        if name == "icl":  # the demo in context is the dataset's first episode, and the task text is the instruction
            assert len(critic.demo_frames) == 10 and critic.instruction.startswith("push")
        if name == "vlm-sd-final-frame":
            assert critic.num_frames == 1 and critic.instruction.startswith("Evaluate the behavior")
        env.close()
    with pytest.raises(ValueError, match="needs the demos"):
        make_reward_env("metaworld/coffee-push", OmegaConf.create({"source": "vlm", "critic": str(tiny_vlm_path),
                                                                    "model": "gvl"}), max_steps=4)


def test_compare_reward_models_gives_each_model_its_text_one_rule_and_every_split():
    """The library behind ``d2r evaluate --reward-model``: VLM-SD variants read the instruction, the baselines the
    task; every model follows the one answer rule; each model is reported on each non-empty split, and equals
    evaluating it alone."""
    from torchrl_d2r.data import PrefixClipDataset
    from torchrl_d2r.optim.reward_model_report import (compare_reward_models, evaluate_reward_model,
                                                       format_reward_model_table)
    from torchrl_d2r.testing import progress_demos

    d_sub = PrefixClipDataset(progress_demos(3, T=8), camera="cam", num_demos=2, num_test=1)
    backend = LastFrameBrightnessBackend()
    reports = compare_reward_models(["vlm-sd", "icl"], backend, d_sub, instruction="Is the lid on?",
                                    task="close the box", answer_rule="renormalize", seed=1, progress=False)
    assert [(r.name.split(" (")[0], r.split) for r in reports] == [("VLM-SD", "optimize"), ("VLM-SD", "test"),
                                                                    ("ICL VLM-SD", "optimize"), ("ICL VLM-SD", "test")]
    assert {r.rule for r in reports} == {"renormalize"}
    texts = [q.content[-1] for q in backend.queries]
    n_clips = len(d_sub)
    assert all("Is the lid on?" in t for t in texts[:n_clips])  # VLM-SD: the instruction
    assert all("close the box" in t and "Is the lid on?" not in t for t in texts[n_clips:])  # ICL: the task
    alone = VLMSuccessDetector(LastFrameBrightnessBackend(), instruction="Is the lid on?", answer_rule="renormalize")
    assert reports[1].as_dict() == evaluate_reward_model(alone, d_sub, "test").as_dict()
    table = format_reward_model_table(reports).splitlines()
    assert len(table) == 1 + len(reports) and table[0].split()[:2] == ["reward", "model"]
    assert table[2].split()[-1] == str(reports[1].malformed)
