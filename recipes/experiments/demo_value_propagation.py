"""Demo value propagation on a fixed buffer: does a TD3/RLPD variant learn the demos' value, and follow them?

No new interaction: the RLPD recipe's own replay (its demos as the offline half, ``--random-episodes`` uniform
random episodes as the online half) and its own agent, loss and optimizers (``recipes/rlpd``, any config and
overrides) train for ``--updates`` updates. At each checkpoint it prints, per third of the demos' time steps:

- ``gap``: ‖π(s) − a_demo‖ on the demo states (does the actor follow the demos?);
- ``q_demo``: Q(s, a_demo), the mean over heads, against ``return``: the demos' true discounted return
  γ^(T−1−t) (the reward is paid once, at the last step T−1).

One line per variant (``--variant NAME=override,override``), so the variants compare side by side:

    python recipes/experiments/demo_value_propagation.py --demos outputs/demos/metaworld_drawer-open \\
        --variant "10 heads, hard=network.num_heads=10,network.num_min_heads=2,optim.actor_clamp=hard" \\
        --variant "2 heads (config_td3)=" --variant "2 heads + BC=optim.bc_coef=0.1"
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # the `recipes` package


def _compose(demos: str, overrides: list[str], config: str):
    from recipes.common import compose_recipe

    return compose_recipe("rlpd", config, [f"demos.path={demos}", *overrides])


def demo_thirds(buffer_demos, horizon: int) -> list[torch.Tensor]:
    """Row indices of the demos' first, middle and last third of time steps (demos are whole episodes)."""
    t = torch.arange(buffer_demos.shape[0]) % horizon
    edges = [0, horizon // 3, 2 * horizon // 3, horizon]
    return [((t >= a) & (t < b)).nonzero().squeeze(-1) for a, b in zip(edges[:-1], edges[1:])]


@torch.no_grad()
def measure(loss, demos, thirds, gamma: float, horizon: int) -> list[dict]:
    t = torch.arange(demos.shape[0]) % horizon
    action = loss.actor_action(demos)
    q = loss.qvalues(demos, demos["action"]).mean(-1)
    ret = gamma ** (horizon - 1 - t).float()
    return [{"gap": (action[i] - demos["action"][i]).norm(dim=-1).mean().item(), "q_demo": q[i].mean().item(),
             "return": ret[i].mean().item()} for i in thirds]


def run_variant(demos_path: str, overrides: list[str], *, config: str, updates: int, checkpoints: list[int],
                random_episodes: int, seed: int) -> dict:
    import recipes.common.utils as common
    import recipes.rlpd.utils as rlpd
    from torchrl_d2r.objectives.update import optimize_step

    cfg = _compose(demos_path, [f"env.seed={seed}", f"collector.warmup_episodes={random_episodes}", *overrides],
                   config)
    torch.manual_seed(seed)
    env = common.make_environment(cfg)
    actor, qnet = rlpd.make_rlpd_agent(cfg, env)
    loss, updater = rlpd.make_loss_module(cfg, env, actor, qnet)
    optimizer = rlpd.make_optimizer(cfg, loss)
    keys, rb = rlpd.make_replay_buffer(cfg, env)
    rlpd.warm_up_randomly(cfg, env, rb, keys, None)
    _, demos = common.make_demo_data(cfg, env)  # the offline half, read again for the measurements
    horizon = cfg.env.max_steps
    thirds = demo_thirds(demos, horizon)
    rows, start = {}, time.perf_counter()
    for step in tqdm(range(1, updates + 1), desc="updates", leave=False):
        optimize_step(loss, rb.sample(), (optimizer,), updater)
        if step in checkpoints:
            rows[step] = measure(loss, demos, thirds, cfg.optim.gamma, horizon)
    env.close(raise_if_closed=False)
    return {"rows": rows, "ms_per_update": 1000 * (time.perf_counter() - start) / updates}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", required=True, help="a LeRobot demo dataset (d2r collect)")
    parser.add_argument("--config", default="config_td3", help="the RLPD recipe config the variants start from")
    parser.add_argument("--variant", action="append", required=True,
                        help="NAME=override,override (hydra overrides of --config; empty: the config itself)")
    parser.add_argument("--updates", type=int, default=1500)
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[500, 1500])
    parser.add_argument("--random-episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    results = {}
    for spec in args.variant:
        name, _, over = spec.partition("=")
        overrides = [o for o in over.split(",") if o]
        res = run_variant(args.demos, overrides, config=args.config, updates=args.updates,
                          checkpoints=[c for c in args.checkpoints if c <= args.updates],
                          random_episodes=args.random_episodes, seed=args.seed)
        results[name] = {"overrides": overrides, **res}
        print(f"{name}: {res['ms_per_update']:.0f} ms/update", flush=True)
    print("\n| variant | updates | ‖π(s)−a_demo‖ 1st / 2nd / 3rd | Q(s, a_demo) 1st / 2nd / 3rd | demos' return |")
    print("|---|---|---|---|---|")
    for name, res in results.items():
        for step, rows in res["rows"].items():
            fmt = lambda k: " / ".join(f"{r[k]:.2f}" for r in rows)  # noqa: E731
            print(f"| {name} | {step} | {fmt('gap')} | {fmt('q_demo')} | {fmt('return')} |")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
