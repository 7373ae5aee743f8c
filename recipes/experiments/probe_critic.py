"""What a trained IBRL / RLPD-TD3 agent thinks of its demos: actor–demo action gap and Q along the demos.

A diagnostic for runs that find no success: does the RL actor reproduce the demo actions, and does the critic
value the demo actions above the actor's own? Rebuilds the agent from a run's hydra config and checkpoint
(``reward_hacking.py`` runs: ``<OUT>/<name>/hydra/.hydra/config.yaml`` and a ``checkpoint.pt`` below ``<OUT>/<name>``),
then on the run's demos prints, per third of the demo time, the mean L2 distance ‖π(s) − a_demo‖, and the
critic's mean-over-heads Q(s, a_demo) and Q(s, π(s)).

    .venv/bin/python recipes/experiments/probe_critic.py outputs/experiments/s4/rlpd_td3/rlpd_td3_assembly_gt_s0
"""
from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # the `recipes` package


def load_agent(run: Path):
    """``(cfg, env, actor, qnet)`` with the checkpoint's parameters in the modules. The config is the one the
    checkpoint saved (older checkpoints: the run's ``hydra/.hydra/config.yaml``)."""
    from recipes.common.utils import make_environment

    checkpoints = sorted(run.glob("**/checkpoint.pt"))
    if not checkpoints:
        raise FileNotFoundError(f"{run}: no checkpoint.pt below it; is the run finished?")
    checkpoint = checkpoints[-1]
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)  # a GPU run's checkpoint reads here too
    cfg = OmegaConf.create(state["config"]) if "config" in state else OmegaConf.load(
        run / "hydra" / ".hydra" / "config.yaml")
    is_ibrl = "bc" in cfg
    utils = importlib.import_module("recipes.ibrl.utils" if is_ibrl else "recipes.rlpd.utils")
    env = make_environment(cfg)
    if is_ibrl:
        actor, bc, qnet = utils.make_ibrl_agent(cfg, env)
        loss = utils.make_loss_module(cfg, env, actor, bc, qnet)[0]
    else:
        if cfg.agent != "td3":
            raise ValueError(f"{run}: agent={cfg.agent}; the probe reads deterministic actors (ibrl, rlpd td3).")
        actor, qnet = utils.make_rlpd_agent(cfg, env)
        loss = utils.make_loss_module(cfg, env, actor, qnet)[0]
    loss.actor_network_params.load_state_dict(state["actor"])
    loss.qvalue_network_params.load_state_dict(state["qvalue"])
    loss.actor_network_params.to_module(actor)
    loss.qvalue_network_params.to_module(qnet)
    return cfg, env, actor, qnet


@torch.no_grad()
def probe(run: Path) -> list[dict[str, float]]:
    """Per third of each demo's time: action gap, Q(s, a_demo), Q(s, π(s)) (means over demos and heads)."""
    from torchrl_d2r.rl.transitions import demo_transitions, transition_keys

    cfg, env, actor, qnet = load_agent(run)
    demos = demo_transitions(cfg.demos.path, transition_keys(cfg.env.pixels), pixels=cfg.env.pixels,
                             num_demos=cfg.demos.num_demos)
    ends = torch.nonzero(demos["next", "done"].reshape(-1)).flatten().tolist()
    starts = [0] + [e + 1 for e in ends[:-1]]
    rows = [dict(gap=[], q_demo=[], q_actor=[]) for _ in range(3)]
    for start, end in zip(starts, ends):
        ep = demos[start:end + 1]
        policy_action = actor(ep.exclude("action").clone())["action"]
        q_demo = qnet(ep.clone())["state_action_value"].mean(-1)
        q_actor = qnet(ep.clone().set("action", policy_action))["state_action_value"].mean(-1)
        gap = (policy_action - ep["action"]).norm(dim=-1)
        for third, idx in enumerate(torch.tensor_split(torch.arange(len(ep)), 3)):
            rows[third]["gap"].append(gap[idx].mean())
            rows[third]["q_demo"].append(q_demo[idx].mean())
            rows[third]["q_actor"].append(q_actor[idx].mean())
    env.close(raise_if_closed=False)
    return [{k: float(torch.stack(v).mean()) for k, v in row.items()} for row in rows]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders of reward_hacking.py (OUT/<name>)")
    args = parser.parse_args()
    print("| run | demo time | ‖π(s) − a_demo‖ | Q(s, a_demo) | Q(s, π(s)) |")
    print("|---|---|---|---|---|")
    for run in args.runs:
        for third, row in zip(("first third", "middle third", "last third"), probe(run)):
            print(f"| {run} | {third} | {row['gap']:.3f} | {row['q_demo']:.3f} | {row['q_actor']:.3f} |")


if __name__ == "__main__":
    main()
