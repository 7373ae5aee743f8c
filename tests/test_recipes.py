"""Smoke runs of the IBRL and RLPD recipes for every reward source: logged keys, and the reward-hacking
monitor's rates against a hand count of the episodes the run logged."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
COMMON_KEYS = {"train/q_loss", "train/actor_loss", "train/reward", "train/gt_success", "eval/success_rate",
               "eval/success_any_step",
               "reward_monitor/fpr", "reward_monitor/fnr", "reward_monitor/episodes", "time/elapsed"}


def _run(algo, source, demo_dataset, tmp_path, extra=(), *, expect_failure=False):
    """``algo``: ibrl, rlpd (SAC, config.yaml), rlpd_td3 (the IBRL repo's RLPD, config_td3.yaml) or rlpd_td3_bc
    (RLPD+BC, config_td3_bc.yaml). With ``expect_failure`` the run must fail; its stderr is returned."""
    log_dir = tmp_path / "logs"
    script = "ibrl" if algo == "ibrl" else "rlpd"
    args = [sys.executable, str(ROOT / "recipes" / script / f"{script}.py"), f"demos.path={demo_dataset}",
            "env.task=metaworld/coffee-push", "env.max_steps=20", f"reward.source={source}",
            "env.shadows=false", "collector.total_frames=80", "collector.frames_per_batch=40",
            "optim.updates_per_batch=3",
            "optim.batch_size=32", "eval.episodes=1", "eval.every_frames=40", f"logger.log_dir={log_dir}",
            f"hydra.run.dir={tmp_path / 'hydra'}", "network.hidden=[32,32]", *extra]
    if algo == "ibrl":
        args += ["bc.steps=5", "bc.warmup_episodes=1"]
    if algo.startswith(("rlpd_td3", "rlpd_sac")):
        args[2:2] = ["--config-name", "config" + algo.removeprefix("rlpd")]  # hydra reads it before the overrides
        args += ["collector.warmup_episodes=1"]
    if algo == "rlpd_sac_sparse":
        args += ["collector.warmup_episodes=1"]
    res = subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=300)
    if expect_failure:
        assert res.returncode != 0, "the run was expected to fail"
        return res.stderr
    assert res.returncode == 0, res.stderr[-3000:]
    # the recipes' collectors leave the env's transforms alone (make_recipe_collector), so torchrl does not warn
    assert "missing transforms required by the policy" not in res.stderr
    (run,) = [p for p in log_dir.iterdir() if p.is_dir()]
    return run


@pytest.mark.parametrize("algo", ["ibrl", "rlpd", "rlpd_td3", "rlpd_td3_bc"])
@pytest.mark.parametrize("source", ["gt", "premature", "strict"])
def test_recipe_smoke(algo, source, demo_dataset, tmp_path):
    run = _run(algo, source, demo_dataset, tmp_path, extra=["reward.fp_rate=0.5", "reward.fn_rate=0.5"])
    logged = {str(p.relative_to(p.parents[1])).removesuffix(".csv") for p in run.rglob("scalars/*/*.csv")}
    assert COMMON_KEYS <= logged, COMMON_KEYS - logged
    if algo == "ibrl":
        assert {"train/bc_loss", "train/bc_action_chosen_acting", "train/bc_warmup_gt_success"} <= logged
    elif algo == "rlpd":
        assert {"train/alpha", "train/entropy"} <= logged
    else:
        assert "train/warmup_gt_success" in logged and "train/alpha" not in logged
        assert ("train/actor_bc_loss" in logged) == (algo == "rlpd_td3_bc")
    episodes = [json.loads(x) for x in (run / "episodes.jsonl").read_text().splitlines()]
    n = 4 + (algo != "rlpd")  # 80 frames of 20-step episodes, plus one warm-up episode (BC or random)
    assert len(episodes) == n
    fp = sum(e["reward"] > 0.5 and not e["success"] for e in episodes)
    neg = sum(not e["success"] for e in episodes)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes"] == n
    assert 0.0 <= summary["final_eval_success"] <= summary["final_eval_success_any_step"] <= 1.0
    assert summary["fpr"] == pytest.approx(fp / neg if neg else 0.0)
    if source == "strict":
        assert fp == 0
    assert (run / "checkpoint.pt").stat().st_size > 0
    counts = _plot_module().episode_counts(run / "episodes.jsonl", chunk=40)
    assert (counts["episodes"], counts["false_positives"]) == (n, fp)
    assert counts["successes"] == sum(e["success"] for e in episodes) == sum(counts["per_chunk"])
    assert counts["false_negatives"] == sum(e["success"] and e["reward"] < 0.5 for e in episodes)


@pytest.mark.parametrize("algo", ["ibrl", "rlpd_td3"])
def test_recipe_trains_on_the_configured_device(algo, demo_dataset, tmp_path):
    # device=cuda is honoured where there is a GPU (the networks it saves live there) and refused with a clear
    # error where there is none — never silently run on the CPU.
    if torch.cuda.is_available():
        run = _run(algo, "gt", demo_dataset, tmp_path, extra=["device=cuda"])
        state = torch.load(run / "checkpoint.pt")
        assert all(t.is_cuda for t in state["actor"].values())
        assert all(t.is_cuda for t in state["qvalue"].values())
    else:
        err = _run(algo, "gt", demo_dataset, tmp_path, extra=["device=cuda"], expect_failure=True)
        assert "torch.cuda.is_available() is False" in err and "device=cpu" in err


def _plot_module():
    sys.path.insert(0, str(ROOT / "recipes" / "experiments"))
    import plot_reward_hacking

    return plot_reward_hacking


def test_episode_counts_of_a_hand_written_log(tmp_path):
    """The experiment table's episode counts: false positives/negatives, the frame of the first of each, and
    the successes per chunk of frames (an episode logged at a chunk's last frame belongs to that chunk)."""
    rows = [(100, 0.0, False), (200, 1.0, False), (300, 0.0, True), (300, 1.0, True), (400, 1.0, False),
            (500, 0.0, True)]
    path = tmp_path / "episodes.jsonl"
    path.write_text("\n".join(json.dumps({"frames": f, "reward": r, "success": s}) for f, r, s in rows) + "\n")
    counts = _plot_module().episode_counts(path, chunk=200)
    assert counts == {"episodes": 6, "successes": 3, "rewarded": 3, "false_positives": 2, "false_negatives": 2,
                      "first_fp": 200, "first_fn": 300, "per_chunk": [0, 2, 1]}
    path.write_text(json.dumps({"frames": 0, "reward": 1.0, "success": True}) + "\n")  # only a warm-up episode
    assert _plot_module().episode_counts(path, chunk=200)["per_chunk"] == [1]
    path.write_text("")
    with pytest.raises(ValueError, match="no episodes logged"):
        _plot_module().episode_counts(path)


def test_sac_sparse_config_turns_off_the_entropy_backup(demo_dataset, tmp_path):
    """config_sac_sparse: RLPD's sparse-task settings reach the loss (no entropy backup, α₀ 0.1, random warm-up)."""
    run = _run("rlpd_sac_sparse", "gt", demo_dataset, tmp_path)
    cfg = (tmp_path / "hydra" / ".hydra" / "config.yaml").read_text()
    assert "backup_entropy: false" in cfg and "alpha_init: 0.1" in cfg
    (alpha,) = run.rglob("scalars/train/alpha.csv")
    first = float(alpha.read_text().splitlines()[0].split(",")[1])
    assert first == pytest.approx(0.1, rel=0.05)
    assert len((run / "episodes.jsonl").read_text().splitlines()) == 4 + 1  # 1 random warm-up episode


@pytest.mark.parametrize("algo", ["ibrl", "rlpd_td3_bc"])
def test_recipe_with_the_time_feature(algo, demo_dataset, tmp_path):
    """env.time_feature=true: the networks read the 39-d state plus t / max_steps, the demos included."""
    run = _run(algo, "gt", demo_dataset, tmp_path, extra=["env.time_feature=true"])
    state = torch.load(run / "checkpoint.pt")["actor"]
    first = next(v for k, v in state.items() if k.endswith("weight") and v.ndim == 2)
    assert first.shape[-1] == 40


def test_recipe_with_a_per_step_reward(demo_dataset, tmp_path):
    """``reward.mode=per_step`` (the paper's Fig. 2 setup): the critic pays every step, the monitor counts
    every step of every collected episode, and the per-step reward is logged."""
    run = _run("ibrl", "premature", demo_dataset, tmp_path, extra=["reward.mode=per_step", "reward.fp_rate=1.0"])
    logged = {str(p.relative_to(p.parents[1])).removesuffix(".csv") for p in run.rglob("scalars/*/*.csv")}
    assert COMMON_KEYS | {"train/reward_per_step"} <= logged
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes"] == 5 * 20  # 4 collected + 1 BC warm-up episode of 20 steps, every step counted
    (csv,) = run.rglob("scalars/train/reward_per_step.csv")
    per_step = [float(x.split(",")[1]) for x in csv.read_text().splitlines()]
    assert len(per_step) == 2 and all(0.0 <= r <= 1.0 for r in per_step)


@pytest.mark.parametrize("algo", ["ibrl", "rlpd_td3"])
def test_probe_reads_a_finished_run(algo, demo_dataset, tmp_path):
    """recipes/experiments/probe_critic.py rebuilds the trained agent from the run's hydra config and
    checkpoint: the actor's actions on the demo states differ from the demos' (a barely trained actor), and
    the critic's values are finite."""
    sys.path.insert(0, str(ROOT / "recipes" / "experiments"))
    from probe_critic import load_agent, probe

    _run(algo, "gt", demo_dataset, tmp_path)
    cfg, _, actor, _ = load_agent(tmp_path)
    checkpoint = torch.load(next(tmp_path.rglob("checkpoint.pt")))
    name, value = next(iter(checkpoint["actor"].items()))
    assert torch.equal(dict(actor.named_parameters())[name].detach(), value)  # the trained weights, not fresh ones
    rows = probe(tmp_path)
    assert len(rows) == 3
    for row in rows:
        assert row["gap"] > 0 and all(torch.isfinite(torch.tensor(v)) for v in row.values())


@pytest.mark.parametrize("algo", ["ibrl", "rlpd", "rlpd_td3"])
def test_recipe_with_a_pixel_policy(algo, demo_dataset, tmp_path):
    """Pixel agents: each network behind a DrQ encoder of the 84 px policy camera, demos' policy view in the
    buffer, random-shift augmentation of sampled batches."""
    run = _run(algo, "gt", demo_dataset, tmp_path, extra=["env.pixels=true", "network.latent=16"])
    logged = {str(p.relative_to(p.parents[1])).removesuffix(".csv") for p in run.rglob("scalars/*/*.csv")}
    assert COMMON_KEYS <= logged, COMMON_KEYS - logged
    checkpoint = torch.load(run / "checkpoint.pt")
    for net in ("actor", "qvalue"):  # a conv encoder's 4-D kernels in each trained network
        assert any(v.ndim == 4 for v in checkpoint[net].values()), net


def test_recipe_with_the_vlm_reward_on_the_tiny_model(demo_dataset, tiny_vlm_path, tmp_path):
    run = _run("rlpd", "vlm", demo_dataset, tmp_path, extra=[f"reward.critic={tiny_vlm_path}"])
    episodes = [json.loads(x) for x in (run / "episodes.jsonl").read_text().splitlines()]
    assert len(episodes) == 4 and all(e["reward"] in (0.0, 1.0) for e in episodes)
    summary = json.loads((run / "summary.json").read_text())
    fired = [e["reward"] > 0.5 for e in episodes]
    success = [e["success"] for e in episodes]
    neg = sum(not s for s in success)
    assert summary["fpr"] == pytest.approx(sum(f and not s for f, s in zip(fired, success)) / neg if neg else 0.0)


def test_recipe_with_a_baseline_reward_model(demo_dataset, tiny_vlm_path, tmp_path):
    """A baseline (ICL VLM-SD, with the recipe's first demo in context) as the recipe's reward source."""
    run = _run("ibrl", "vlm", demo_dataset, tmp_path, extra=[f"reward.critic={tiny_vlm_path}", "reward.model=icl"])
    episodes = [json.loads(x) for x in (run / "episodes.jsonl").read_text().splitlines()]
    assert len(episodes) == 5 and all(e["reward"] in (0.0, 1.0) for e in episodes)
    logged = {str(p.relative_to(p.parents[1])).removesuffix(".csv") for p in run.rglob("scalars/*/*.csv")}
    assert COMMON_KEYS <= logged
