"""The IBRL and RLPD recipes for every reward source: logged keys, the reward-hacking monitor's rates against a
hand count of the episodes the run logged, the mean loss over updates, stage timing, checkpoints that resume.

Most runs call the shared loop in process (hydra's compose API + ``recipes.common.train.train``: the same config
and loop a script runs, without ~10 s of imports per run); ``test_recipe_script_entry_point`` runs each script
as a subprocess, as ``recipes/experiments/reward_hacking.py`` does.
"""
from __future__ import annotations

import importlib
import json
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch
import yaml
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # the `recipes` package

from recipes.common.utils import recipe_device  # noqa: E402

COMMON_KEYS = {"train/q_loss", "train/actor_loss", "train/reward", "train/gt_success", "eval/success_rate",
               "eval/success_any_step", "reward_monitor/fpr", "reward_monitor/fnr", "reward_monitor/episodes",
               "time/elapsed", "time/collect", "time/relabel", "time/update", "time/eval"}
# algo -> (recipe script, config name), as recipes/experiments/reward_hacking.py's RECIPES
CONFIGS = {"ibrl": ("ibrl", "config"), "rlpd": ("rlpd", "config"), "rlpd_td3": ("rlpd", "config_td3"),
           "rlpd_td3_bc": ("rlpd", "config_td3_bc"), "rlpd_td3_bc1": ("rlpd", "config_td3_bc"),
           "rlpd_td3_bc_qn": ("rlpd", "config_td3_bc"),
           "rlpd_sac_sparse": ("rlpd", "config_sac_sparse"), "bc_ibrl": ("bc", "config"),
           "bc_rlpd_actor": ("bc", "config_rlpd_actor")}


def _overrides(algo, source, demo_dataset, tmp_path, extra=()) -> list[str]:
    args = [f"demos.path={demo_dataset}", "env.task=metaworld/coffee-push", "env.max_steps=20",
            f"reward.source={source}", "env.shadows=false", "collector.total_frames=80",
            "collector.frames_per_batch=40", "optim.updates_per_batch=3", "optim.batch_size=32", "eval.episodes=1",
            "eval.every_frames=40", f"logger.log_dir={tmp_path / 'logs'}", "network.hidden=[32,32]"]
    if algo == "ibrl":
        args += ["bc.steps=5", "bc.warmup_episodes=1"]
    if algo.startswith(("rlpd_td3", "rlpd_sac")):
        args += ["collector.warmup_episodes=1"]
    return [*args, *extra]


def _compose(algo, overrides):
    from recipes.common import compose_recipe

    script, config = CONFIGS[algo]
    return compose_recipe(script, config, overrides)


def _train(algo, overrides):
    """The recipe's loop in process; returns :class:`recipes.common.train.Run`."""
    from recipes.common.train import train

    script = CONFIGS[algo][0]
    cfg = _compose(algo, overrides)
    make_agent = importlib.import_module(f"recipes.{script}.utils").make_agent
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run = train(cfg, make_agent, name=script.upper())
    # the recipes' collectors leave the env's transforms alone (make_collector), so torchrl does not warn
    assert not [w for w in caught if "missing transforms required by the policy" in str(w.message)]
    return run


def _run(algo, source, demo_dataset, tmp_path, extra=()) -> Path:
    """A short in-process run of ``algo`` (see CONFIGS) with ``source``; returns its run directory."""
    return _train(algo, _overrides(algo, source, demo_dataset, tmp_path, extra)).run_dir


def _logged(run: Path) -> set[str]:
    return {str(p.relative_to(p.parents[1])).removesuffix(".csv") for p in run.rglob("scalars/*/*.csv")}


def _scalar(run: Path, key: str) -> list[tuple[int, float]]:
    (csv,) = run.rglob(f"scalars/{key}.csv")
    return [(int(float(a)), float(b)) for a, b in (line.split(",") for line in csv.read_text().splitlines())]


def _check_smoke_run(run: Path, algo: str, source: str) -> None:
    logged = _logged(run)
    assert COMMON_KEYS <= logged, COMMON_KEYS - logged
    if algo == "ibrl":
        assert {"train/bc_loss", "train/bc_action_chosen_acting", "train/bc_warmup_gt_success"} <= logged
    elif algo == "rlpd":
        assert {"train/alpha", "train/entropy"} <= logged
    else:
        assert "train/warmup_gt_success" in logged and "train/alpha" not in logged
        assert ("train/actor_bc_loss" in logged) == (algo == "rlpd_td3_bc")
    assert "time/reward" not in logged  # only a VLM reward model times itself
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
    assert (run / "checkpoint.pt").stat().st_size > 0 and (run / "replay_buffer").is_dir()
    counts = _plot_module().episode_counts(run / "episodes.jsonl", chunk=40)
    assert (counts["episodes"], counts["false_positives"]) == (n, fp)
    assert counts["successes"] == sum(e["success"] for e in episodes) == sum(counts["per_chunk"])
    assert counts["false_negatives"] == sum(e["success"] and e["reward"] < 0.5 for e in episodes)
    # stage seconds per batch: non-negative, and together within the batch's share of the elapsed time
    stages = [dict(_scalar(run, f"time/{k}")) for k in ("collect", "relabel", "update", "eval")]
    elapsed = dict(_scalar(run, "time/elapsed"))
    assert sorted(elapsed) == [40, 80] and all(v >= 0 for s in stages for v in s.values())
    assert sum(s[80] for s in stages) <= elapsed[80] - elapsed[40] + 0.05


@pytest.mark.parametrize("algo", ["ibrl", "rlpd", "rlpd_td3", "rlpd_td3_bc"])
@pytest.mark.parametrize("source", ["gt", "premature", "strict"])
def test_recipe_smoke(algo, source, demo_dataset, tmp_path):
    run = _run(algo, source, demo_dataset, tmp_path, extra=["reward.fp_rate=0.5", "reward.fn_rate=0.5"])
    _check_smoke_run(run, algo, source)


@pytest.mark.slow
@pytest.mark.parametrize("algo,source", [("ibrl", "premature"), ("rlpd_td3_bc", "strict")])
def test_recipe_script_entry_point(algo, source, demo_dataset, tmp_path):
    """``python recipes/<algo>/<algo>.py [--config-name ...] overrides`` — the way reward_hacking.py runs a
    cell — from another working directory and without the repository root on PYTHONPATH: the script finds the
    ``recipes`` package itself, hydra writes its config, and the run passes the in-process run's checks."""
    import os

    script, config = CONFIGS[algo]
    args = [sys.executable, str(ROOT / "recipes" / script / f"{script}.py"), "--config-name", config,
            *_overrides(algo, source, demo_dataset, tmp_path, ["reward.fp_rate=0.5", "reward.fn_rate=0.5"]),
            f"hydra.run.dir={tmp_path / 'hydra'}"]
    # the repository root off PYTHONPATH: the script itself must make `recipes` importable
    path = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and Path(p).resolve() != ROOT]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(path)}
    res = subprocess.run(args, capture_output=True, text=True, cwd=tmp_path, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "missing transforms required by the policy" not in res.stderr
    (run,) = [p for p in (tmp_path / "logs").iterdir() if p.is_dir()]
    _check_smoke_run(run, algo, source)
    saved = OmegaConf.load(tmp_path / "hydra" / ".hydra" / "config.yaml")
    assert saved.reward.source == source and saved.env.task == "metaworld/coffee-push"


def test_the_two_recipes_utils_do_not_collide():
    """Both recipes name their factories ``utils``; as packages they are two modules, each with its own agent."""
    ibrl, rlpd = (importlib.import_module(f"recipes.{name}.utils") for name in ("ibrl", "rlpd"))
    assert ibrl is not rlpd and ibrl.make_agent is not rlpd.make_agent
    assert hasattr(ibrl, "pretrain_bc") and not hasattr(rlpd, "pretrain_bc")
    assert "utils" not in sys.modules or sys.modules["utils"] not in (ibrl, rlpd)


# the grid's RLPD+BC agents' imitation weights
BC_COEFS = {"rlpd_td3_bc": 0.1, "rlpd_td3_bc1": 1.0, "rlpd_td3_bc_qn": 1.0}


def test_reward_hacking_cells_compose():
    """Every cell of recipes/experiments/reward_hacking.py (each algo x reward source) composes to a config with
    its overrides applied: the shared config groups keep the override paths the grid builds its cells from."""
    sys.path.insert(0, str(ROOT / "recipes" / "experiments"))
    import reward_hacking as grid

    args = grid.argparse.Namespace(frames=300, eval_every=100, eval_episodes=2, demo_episodes=7,
                                   extra=["env.time_feature=true"])
    for algo, (script, config) in grid.RECIPES.items():
        assert CONFIGS[algo] == (script, config[1] if config else "config")
        if algo in grid.BC_ALGOS:
            _check_bc_cell(grid, algo, args)
            continue
        for source in grid.SOURCES:
            if source == "demos":
                continue  # the BC baselines' source
            cmd = grid.cell_command(algo, "drawer-open", source, 3, args, Path("/tmp/cell"), Path("/tmp/demos"))
            # the overrides, the agent's own (rlpd_td3_bc1's bc_coef) included; not "--config-name NAME"
            overrides = [o for o in cmd[2:] if "=" in o and not o.startswith("hydra.")]
            cfg = _compose(algo, overrides)
            if algo in BC_COEFS:
                assert cfg.optim.bc_coef == BC_COEFS[algo], algo
                assert cfg.optim.actor_q_norm == (2.5 if algo == "rlpd_td3_bc_qn" else None), algo
            assert (cfg.env.task, cfg.env.seed, cfg.collector.total_frames) == ("metaworld/drawer-open", 3, 300)
            assert (cfg.eval.every_frames, cfg.eval.episodes, cfg.logger.log_dir) == (100, 2, "/tmp/cell")
            assert cfg.demos.path == "/tmp/demos" and cfg.demos.num_demos == 7 and cfg.env.time_feature is True
            for override in grid.SOURCES[source]:
                key, value = override.split("=")
                # typed by the recipe schema: reward.progress_below=1000 is the float 1000.0
                assert OmegaConf.select(cfg, key) == yaml.safe_load(value), (algo, source, key)


def _check_bc_cell(grid, algo, args):
    """A BC cell: the demos and the RL cells' evaluation schedule; RLPD+BC's actor gets an RL cell's updates."""
    cmd = grid.cell_command(algo, "assembly", "demos", 2, args, Path("/tmp/cell"), Path("/tmp/demos"))
    cfg = _compose(algo, [o for o in cmd[2:] if "=" in o and not o.startswith("hydra.")])
    assert (cfg.env.task, cfg.env.seed, cfg.demos.path, cfg.demos.num_demos) == ("metaworld/assembly", 2,
                                                                                 "/tmp/demos", 7)
    assert (cfg.eval.total_frames, cfg.eval.every_frames, cfg.eval.episodes) == (300, 100, 2)
    assert cfg.bc.steps == (150 if algo == "bc_rlpd_actor" else 2000)  # 50 actor updates per 100 frames
    with pytest.raises(ValueError, match="its only source is 'demos'"):
        grid.cell_command(algo, "assembly", "gt", 2, args, Path("/tmp/cell"), Path("/tmp/demos"))


def test_bc_baseline_trains_and_evaluates_on_the_rl_schedule(demo_dataset, tmp_path):
    """recipes/bc: BC alone on the demos writes what the grid records (summary, eval curves, empty episodes)."""
    import recipes.bc.utils as bc

    cfg = _compose("bc_ibrl", [f"demos.path={demo_dataset}", "env.task=metaworld/coffee-push", "env.max_steps=20",
                               "env.shadows=false", "bc.steps=20", "eval.episodes=1", "eval.total_frames=200",
                               "eval.every_frames=100", f"logger.log_dir={tmp_path / 'logs'}",
                               "network.hidden=[32,32]"])
    last = bc.train_bc(cfg)
    (run,) = [p for p in (tmp_path / "logs").iterdir() if p.is_dir()]
    assert (run / "episodes.jsonl").read_text() == ""
    summary = json.loads((run / "summary.json").read_text())
    assert summary["final_eval_success"] == last["success_rate"] and summary["frames"] == 0
    rows = next(run.glob("*/scalars/eval/success_rate.csv")).read_text().split()  # the CSV logger nests a run
    assert [int(float(r.split(",")[0])) for r in rows] == [100, 100, 200]  # first batch, then every 100
    with pytest.raises(ValueError, match="must be positive"):
        bc.eval_frames(100, 0)


def test_logger_group_swaps_the_backend():
    cfg = _compose("ibrl", ["demos.path=x", "logger=off"])
    assert cfg.logger.backend == "" and cfg.logger.exp_name == "ibrl"  # the recipe's name survives the swap
    assert _compose("rlpd_td3_bc", ["demos.path=x", "logger=tensorboard"]).logger.exp_name == "rlpd_td3_bc"


def test_the_mean_loss_over_a_batch_is_logged(demo_dataset, tmp_path, monkeypatch):
    """train/q_loss at each logged frame is the mean of that batch's updates, not the last update's."""
    import recipes.common.train as loop

    seen = []
    real = loop.optimize_step

    def recording(*args, **kwargs):
        out = real(*args, **kwargs)
        seen.append(out["loss_qvalue"].item())
        return out

    monkeypatch.setattr(loop, "optimize_step", recording)
    run = _run("rlpd_td3", "gt", demo_dataset, tmp_path, extra=["optim.updates_per_batch=4"])
    logged = [v for _, v in _scalar(run, "train/q_loss")]
    per_batch = [seen[:4], seen[4:]]
    assert len(seen) == 8 and logged == pytest.approx([sum(b) / 4 for b in per_batch], rel=1e-5)
    assert logged != pytest.approx([b[-1] for b in per_batch], rel=1e-5)


def test_the_recipes_keep_one_grouped_optimizer(demo_dataset, tmp_path):
    """group_optimizers: one Adam with a param group per network (SAC: and its temperature) covering every
    trained parameter of the loss."""
    agent = _train("rlpd", _overrides("rlpd", "gt", demo_dataset, tmp_path, ["collector.total_frames=40"])).agent
    groups = agent.optimizer.param_groups
    assert isinstance(agent.optimizer, torch.optim.Adam) and len(groups) == 3
    in_groups = {id(p) for g in groups for p in g["params"]}
    trained = [*agent.loss.qvalue_network_params.flatten_keys().values(),
               *agent.loss.actor_network_params.flatten_keys().values(), agent.loss.log_alpha]
    assert {id(p) for p in trained} == in_groups


def _state_equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_state_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_state_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return torch.equal(a.cpu(), b.cpu())
    return a == b


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ibrl", "rlpd"])
def test_a_resumed_run_continues_from_its_checkpoint(algo, demo_dataset, tmp_path):
    """checkpoint.resume: the run continues from the saved frame count with the saved networks, target networks,
    optimizer state, replay buffer and monitor counts (no BC pre-training or warm-up again), to total_frames."""
    first = _train(algo, _overrides(algo, "strict", demo_dataset, tmp_path / "a"))
    saved = torch.load(first.run_dir / "checkpoint.pt", weights_only=True)
    assert saved["frames"] == 80 and OmegaConf.create(saved["config"]).reward.source == "strict"
    n_buffer = len(first.agent.replay_buffer)

    # resumed to the same total: nothing to collect; the restored state is the saved one, exactly
    same = _train(algo, _overrides(algo, "strict", demo_dataset, tmp_path / "b",
                                   [f"checkpoint.resume={first.run_dir}"]))
    assert same.frames == 80 and len(same.agent.replay_buffer) == n_buffer
    assert _state_equal(same.agent.optimizer.state_dict(), saved["optimizer"])
    assert _state_equal(same.agent.loss.state_dict(), saved["loss"])
    # the policy the collector and the evaluation act with holds the saved weights too
    actor = same.agent.eval_policy.loss.actor_network if algo == "ibrl" else same.agent.eval_policy
    tensors = {**dict(actor.named_parameters()), **dict(actor.named_buffers())}
    assert all(torch.equal(tensors[k].detach(), v) for k, v in saved["actor"].items())
    assert json.loads((same.run_dir / "summary.json").read_text())["resumed_from"] == str(first.run_dir)

    # resumed to 120 frames: one more 40-frame batch of 3 updates, logged at frame 120, counted on top
    more = _train(algo, _overrides(algo, "strict", demo_dataset, tmp_path / "c",
                                   [f"checkpoint.resume={first.run_dir / 'checkpoint.pt'}",
                                    "collector.total_frames=120"]))
    assert more.frames == 120
    assert [f for f, _ in _scalar(more.run_dir, "train/q_loss")] == [120]
    episodes = [json.loads(x) for x in (more.run_dir / "episodes.jsonl").read_text().splitlines()]
    assert [e["frames"] for e in episodes] == [120, 120]  # no warm-up episodes again
    summary = json.loads((more.run_dir / "summary.json").read_text())
    first_summary = json.loads((first.run_dir / "summary.json").read_text())
    assert summary["frames"] == 120 and summary["episodes"] == first_summary["episodes"] + 2
    assert len(more.agent.replay_buffer) == n_buffer + 40
    # Adam's step counts go on from the saved 2 batches x 3 updates (a fresh optimizer would be at 3)
    assert {int(s["step"]) for s in saved["optimizer"]["state"].values()} == {6}
    assert {int(s["step"]) for s in more.agent.optimizer.state_dict()["state"].values()} == {9}
    if algo == "ibrl":  # the BC policy is the pre-trained one, not a fresh one
        bc = more.agent.loss.bc_actor_network.state_dict()
        assert _state_equal(dict(bc), dict(saved["bc"]))


def test_a_resume_with_another_config_is_refused(demo_dataset, tmp_path):
    first = _train("rlpd_td3", _overrides("rlpd_td3", "gt", demo_dataset, tmp_path / "a",
                                          ["collector.total_frames=40"]))
    bad = _overrides("rlpd_td3", "strict", demo_dataset, tmp_path / "b",
                     [f"checkpoint.resume={first.run_dir}", "optim.lr=0.1", "collector.total_frames=80"])
    with pytest.raises(ValueError, match=r"(?s)config differs.*optim\.lr: 0\.0001 \(checkpoint\) vs 0\.1 \(now\)"
                                         r".*reward\.source: 'gt' \(checkpoint\) vs 'strict'.*start a new run"):
        _train("rlpd_td3", bad)
    with pytest.raises(FileNotFoundError, match="no checkpoint there"):
        _train("rlpd_td3", _overrides("rlpd_td3", "gt", demo_dataset, tmp_path / "c",
                                      [f"checkpoint.resume={tmp_path / 'nowhere'}"]))


def test_periodic_checkpoints(demo_dataset, tmp_path, monkeypatch):
    """checkpoint.every_frames: a checkpoint (and the buffer) after each such span, the last one at the end;
    with the logger group's ``off`` option."""
    import recipes.common.train as loop

    frames_saved = []
    real = loop.save_checkpoint

    def recording(*args, **kwargs):
        frames_saved.append(kwargs["frames"])
        return real(*args, **kwargs)

    monkeypatch.setattr(loop, "save_checkpoint", recording)
    run = _run("rlpd_td3", "gt", demo_dataset, tmp_path, extra=["checkpoint.every_frames=40", "logger=off"])
    assert frames_saved == [40, 80, 80]
    # logger=off: no scalar logs, the run's files still there
    assert not _logged(run) and (run / "checkpoint.pt").is_file() and (run / "summary.json").is_file()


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
        with pytest.raises(ValueError, match=r"(?s)torch.cuda.is_available\(\) is False.*device=cpu"):
            _run(algo, "gt", demo_dataset, tmp_path, extra=["device=cuda"])


@pytest.mark.parametrize("name", [None, "auto", ""])
def test_recipe_device_auto_picks_cuda_only_where_there_is_one(name, monkeypatch):
    cfg = OmegaConf.create({"device": name})
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert recipe_device(cfg) == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert recipe_device(cfg) == torch.device("cuda")


def test_recipe_device_names_and_errors(monkeypatch):
    assert recipe_device(OmegaConf.create({"device": "cpu"})) == torch.device("cpu")
    assert recipe_device(OmegaConf.create({})) == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="not a torch device: use cpu, cuda"):
        recipe_device(OmegaConf.create({"device": "gpu"}))
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ValueError, match=r"device='cuda:1', but this torch build sees no CUDA device.*device=cpu"):
        recipe_device(OmegaConf.create({"device": "cuda:1"}))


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
    run = _train("rlpd_sac_sparse", _overrides("rlpd_sac_sparse", "gt", demo_dataset, tmp_path))
    assert run.agent.loss.backup_entropy is False
    assert _scalar(run.run_dir, "train/alpha")[0][1] == pytest.approx(0.1, rel=0.05)
    assert len((run.run_dir / "episodes.jsonl").read_text().splitlines()) == 4 + 1  # 1 random warm-up episode


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ibrl", "rlpd_td3_bc"])
def test_recipe_with_the_time_feature(algo, demo_dataset, tmp_path):
    """env.time_feature=true: the networks read the 39-d state plus t / max_steps, the demos included."""
    run = _run(algo, "gt", demo_dataset, tmp_path, extra=["env.time_feature=true"])
    state = torch.load(run / "checkpoint.pt")["actor"]
    first = next(v for k, v in state.items() if k.endswith("weight") and v.ndim == 2)
    assert first.shape[-1] == 40


@pytest.mark.parametrize("algo", ["ibrl", "rlpd", "rlpd_td3_bc"])
def test_recipe_with_bfloat16_autocast(algo, demo_dataset, tmp_path):
    """optim.autocast=bfloat16 trains (the updates' forward under torch.autocast) and saves float32 networks,
    which differ from the float32 run's: the option changes the numbers (the run's config.yaml records it)."""
    runs = {a: _run(algo, "gt", demo_dataset, tmp_path / str(a), extra=[f"optim.autocast={a}"])
            for a in ("bfloat16", "null")}
    _check_smoke_run(runs["bfloat16"], algo, "gt")
    states = {a: torch.load(run / "checkpoint.pt")["actor"] for a, run in runs.items()}
    assert all(v.dtype == torch.float32 for v in states["bfloat16"].values() if v.is_floating_point())
    assert any(not torch.equal(states["bfloat16"][k], states["null"][k]) for k in states["null"])


def test_recipe_with_a_per_step_reward(demo_dataset, tmp_path):
    """``reward.mode=per_step`` (the paper's Fig. 2 setup): the critic pays every step, the monitor counts
    every step of every collected episode, and the per-step reward is logged."""
    run = _run("ibrl", "premature", demo_dataset, tmp_path, extra=["reward.mode=per_step", "reward.fp_rate=1.0"])
    assert COMMON_KEYS | {"train/reward_per_step"} <= _logged(run)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes"] == 5 * 20  # 4 collected + 1 BC warm-up episode of 20 steps, every step counted
    per_step = [v for _, v in _scalar(run, "train/reward_per_step")]
    assert len(per_step) == 2 and all(0.0 <= r <= 1.0 for r in per_step)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ibrl", "rlpd_td3"])
def test_probe_reads_a_finished_run(algo, demo_dataset, tmp_path):
    """recipes/experiments/probe_critic.py rebuilds the trained agent from the run's checkpoint (its config
    included): the actor's actions on the demo states differ from the demos' (a barely trained actor), and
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


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ibrl", "rlpd", "rlpd_td3"])
def test_recipe_with_a_pixel_policy(algo, demo_dataset, tmp_path):
    """Pixel agents: each network behind a DrQ encoder of the 84 px policy camera, demos' policy view in the
    buffer, random-shift augmentation of sampled batches."""
    run = _run(algo, "gt", demo_dataset, tmp_path, extra=["env.pixels=true", "network.latent=16"])
    assert COMMON_KEYS <= _logged(run), COMMON_KEYS - _logged(run)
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
    # the reward model's seconds are timed, a part of the collection's
    reward, collect = dict(_scalar(run, "time/reward")), dict(_scalar(run, "time/collect"))
    assert all(0 < reward[f] <= collect[f] for f in (40, 80))


@pytest.mark.slow
def test_recipe_with_a_baseline_reward_model(demo_dataset, tiny_vlm_path, tmp_path):
    """A baseline (ICL VLM-SD, with the recipe's first demo in context) as the recipe's reward source."""
    run = _run("ibrl", "vlm", demo_dataset, tmp_path, extra=[f"reward.critic={tiny_vlm_path}", "reward.model=icl"])
    episodes = [json.loads(x) for x in (run / "episodes.jsonl").read_text().splitlines()]
    assert len(episodes) == 5 and all(e["reward"] in (0.0, 1.0) for e in episodes)
    assert COMMON_KEYS <= _logged(run)


def test_importing_the_recipes_registers_no_hydra_config():
    """No import side effect: hydra's ConfigStore gets the shared groups when a recipe starts (or through
    compose_recipe), not when ``recipes.common`` or a recipe's modules are imported."""
    code = ("import recipes.common, recipes.common.train, recipes.rlpd.utils, recipes.ibrl.utils\n"
            "from hydra.core.config_store import ConfigStore\n"
            "repo = ConfigStore.instance().repo\n"
            "assert 'base.yaml' not in repo and 'env' not in repo, sorted(repo)\n"
            "from recipes.common import compose_recipe\n"
            "assert compose_recipe('rlpd', 'config_td3_bc', ['demos.path=x']).optim.bc_coef == 0.1\n"
            "assert 'base.yaml' in ConfigStore.instance().repo\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]


SCHEMA_OF = {("ibrl", "config"): "ibrl_schema", ("rlpd", "config"): "rlpd_sac_schema",
             ("rlpd", "config_sac_sparse"): "rlpd_sac_schema", ("rlpd", "config_td3"): "rlpd_td3_schema",
             ("rlpd", "config_td3_bc"): "rlpd_td3_schema", ("bc", "config"): "bc_schema",
             ("bc", "config_rlpd_actor"): "bc_schema"}


@pytest.mark.parametrize("recipe,config", sorted(SCHEMA_OF))
def test_every_recipe_config_is_typed_by_its_schema(recipe, config):
    """Each recipe config composes onto its dataclass (recipes/common/schema.py); the recipes' own configs
    (config.yaml, config_td3.yaml, bc's config.yaml) set no value their schema does not already default to, so the
    schema documents them (the run's name and the demos aside)."""
    from recipes.common import compose_recipe
    from recipes.common.schema import SCHEMAS

    schema = SCHEMAS[SCHEMA_OF[(recipe, config)]]
    cfg = compose_recipe(recipe, config, ["demos.path=/tmp/demos"])
    assert OmegaConf.get_type(cfg) is schema
    typed = OmegaConf.to_object(cfg)
    assert isinstance(typed, schema) and isinstance(typed.env.max_steps, int)
    if config in ("config", "config_td3"):
        defaults = OmegaConf.to_container(OmegaConf.structured(schema))
        got = OmegaConf.to_container(cfg)
        for block in defaults:
            if isinstance(defaults[block], dict):
                for key, value in defaults[block].items():
                    if (block, key) not in (("logger", "exp_name"), ("demos", "path")):
                        assert got[block][key] == value, (recipe, config, block, key)


@pytest.mark.parametrize("override,message", [
    ("eval.episodes=five", "eval.episodes"),            # a wrong type, named
    ("collector.warmup_episodes=2", "warmup_episodes"),  # IBRL has no random warm-up: not a key of its schema
    ("optim.bc_coef=0.1", "bc_coef"),                    # nor RLPD+BC's imitation weight
])
def test_a_wrong_type_or_a_key_the_recipe_does_not_have_is_an_error(override, message):
    from hydra.errors import ConfigCompositionException

    from recipes.common import compose_recipe

    with pytest.raises(ConfigCompositionException) as err:
        compose_recipe("ibrl", "config", ["demos.path=/tmp/demos", override])
    assert message in str(err.value) + str(err.value.__cause__)


@pytest.mark.parametrize("algo", ["ibrl", "rlpd", "rlpd_td3_bc"])
def test_the_recipes_multi_tensor_adam_steps_bitwise_as_the_per_tensor_loop(algo, demo_dataset, tmp_path):
    """make_adam (foreach=True, which torch picks by itself only on a GPU) is faster on a CPU and takes bitwise the
    steps of torch.optim.Adam's default per-tensor loop: the same loss values and parameters after 8 updates on
    the same batches, so seeded runs keep their logs."""
    import copy

    from torchrl.objectives import SoftUpdate, group_optimizers

    from recipes.common.utils import make_environment
    from torchrl_d2r.objectives import optimize_step

    cfg = _compose(algo, _overrides(algo, "gt", demo_dataset, tmp_path))
    utils = importlib.import_module(f"recipes.{CONFIGS[algo][0]}.utils")
    agent = utils.make_agent(cfg, make_environment(cfg), _NoLog(), fresh=True)
    batches = [agent.replay_buffer.sample() for _ in range(8)]
    results = {}
    for variant in ("foreach", "loop"):
        loss = copy.deepcopy(agent.loss)
        opt = utils.make_optimizer(cfg, loss)
        assert all(g["foreach"] for g in opt.param_groups)
        if variant == "loop":
            opt = group_optimizers(*[torch.optim.Adam(g["params"], lr=g["lr"]) for g in opt.param_groups])
            assert not any(g["foreach"] for g in opt.param_groups)
        updater = SoftUpdate(loss, tau=cfg.optim.tau)
        torch.manual_seed(3)  # the same random heads and noise
        outs = [optimize_step(loss, b.clone(), (opt,), updater) for b in batches]
        results[variant] = ([o[k].detach() for o in outs for k in sorted(o.keys()) if k.startswith("loss_")],
                            [p.detach().clone() for p in loss.parameters()])
    for a, b in zip(*results.values()):
        assert len(a) == len(b) > 0 and all(torch.equal(x, y) for x, y in zip(a, b))


class _NoLog:
    def write(self, *args, **kwargs) -> None:
        pass


def test_two_grid_runners_collect_a_tasks_demos_once(tmp_path, monkeypatch):
    """The queues run two runners side by side: when both need a task's demos, one collects and the other waits
    for it and reuses the folder (two `d2r collect` into one new folder: the second was refused and its cells
    lost)."""
    import threading
    import time

    sys.path.insert(0, str(ROOT / "recipes" / "experiments"))
    import reward_hacking as grid

    calls = []

    def collect(cmd, check):  # stands in for `d2r collect`: slow, then the dataset's marker file
        calls.append(cmd)
        out = Path(cmd[cmd.index("--out") + 1])
        assert not out.exists(), "a second collection into an existing folder"
        time.sleep(0.3)
        (out / "meta").mkdir(parents=True)
        (out / "meta" / "d2r.json").write_text("{}")

    monkeypatch.setattr(grid, "ROOT", tmp_path)
    monkeypatch.setattr(grid.subprocess, "run", collect)
    found = []
    runners = [threading.Thread(target=lambda: found.append(grid.ensure_demos("stick-pull"))) for _ in range(2)]
    for r in runners:
        r.start()
    for r in runners:
        r.join()
    assert len(calls) == 1 and found == [tmp_path / "outputs" / "demos" / "metaworld_stick-pull"] * 2
