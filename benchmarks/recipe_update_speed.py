"""Updates/s of the recipes' own agents (RLPD+BC on assembly, IBRL on drawer-open), now and as the losses were
before 2026-12-22, side by side in one process.

Usage:
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/recipe_update_speed.py [--updates 60] [--rounds 3] \
        [--demos outputs/demos]

Each agent is built by its recipe's ``make_agent`` from the recipe config (RLPD+BC: ``config_td3_bc`` with
``optim.bc_coef=1.0``, 2 heads of 2 x 256; IBRL: ``config``, 10 heads of 2 x 256), its buffer filled as the recipe
fills it (demos, warm-up episodes), and both variants update on the same sampled batches: one update is
``optimize_step`` (the recipes' loss, one backward, Adam, soft update). "Before" puts back what the losses did
before 2026-12-22 (every target head run, the actor loss's critic wrapped in fresh Parameters; see
``ibrl_update_speed.py``) and Adam's per-tensor loop (torch's CPU default; the recipes' ``make_adam`` takes the
multi-tensor one since 2026-12-24, bitwise the same steps). "bf16" is today's loss with the recipes'
``optim.autocast=bfloat16`` (the forward under ``torch.autocast``: other numbers, so an option). Best round of
``--rounds``. Needs the scripted demos of both tasks (``d2r collect --task metaworld/<task> --episodes 3 --out
<demos>/metaworld_<task> --no-shadows``)."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torchrl_d2r  # noqa: F401,I001  (headless MuJoCo before anything imports it)
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the recipes package
sys.path.insert(0, str(ROOT / "benchmarks"))
from ibrl_update_speed import _as_before  # noqa: E402

from recipes.common import compose_recipe  # noqa: E402
from recipes.common.utils import make_environment  # noqa: E402
from torchrl.objectives import group_optimizers  # noqa: E402

from torchrl_d2r.objectives.update import _native_bf16_cpu, optimize_step  # noqa: E402


class _NoLog:
    def write(self, *args, **kwargs) -> None:
        pass


def build(agent: str, demos: Path, before: bool):
    torch.manual_seed(0)
    if agent == "RLPD+BC (assembly, 2 heads)":
        from recipes.rlpd.utils import make_agent

        cfg = compose_recipe("rlpd", "config_td3_bc", [f"demos.path={demos / 'metaworld_assembly'}",
                                                       "env.task=metaworld/assembly", "optim.bc_coef=1.0",
                                                       "collector.warmup_episodes=3"])
    else:
        from recipes.ibrl.utils import make_agent

        cfg = compose_recipe("ibrl", "config", [f"demos.path={demos / 'metaworld_drawer-open'}",
                                                "env.task=metaworld/drawer-open", "bc.warmup_episodes=2",
                                                "bc.steps=10"])
    env = make_environment(cfg)
    out = make_agent(cfg, env, _NoLog())
    if before:
        _as_before(out.loss)
        # and torch.optim.Adam's default on a CPU, the per-tensor loop (the recipes' make_adam: multi-tensor)
        out.optimizer = group_optimizers(*[torch.optim.Adam(g["params"], lr=g["lr"])
                                           for g in out.optimizer.param_groups])
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--demos", type=Path, default=ROOT / "outputs" / "demos")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(f"{torch.backends.cpu.get_cpu_capability()} kernels; native bfloat16 matrix products: "
          f"{_native_bf16_cpu()}")
    print(f"{'agent':<32} {'now':>9} {'before':>9} {'ratio':>6} {'bf16':>9} {'ratio':>6}   "
          f"(updates/s, best of {args.rounds} rounds; ratios against 'now')")
    variants = {"now": (False, None), "before": (True, None), "bf16": (False, torch.bfloat16)}
    for name in ("RLPD+BC (assembly, 2 heads)", "IBRL (drawer-open, 10 heads)"):
        agents = {v: build(name, args.demos, before) for v, (before, _) in variants.items()}
        batches = [agents["now"].replay_buffer.sample() for _ in range(args.updates)]
        best = dict.fromkeys(agents, 0.0)
        for _ in range(args.rounds):
            for v, agent in agents.items():
                autocast = variants[v][1]
                optimize_step(agent.loss, batches[0], (agent.optimizer,), agent.updater, autocast=autocast)  # warm-up
                start = time.perf_counter()
                for batch in batches:
                    optimize_step(agent.loss, batch, (agent.optimizer,), agent.updater, autocast=autocast)
                best[v] = max(best[v], len(batches) / (time.perf_counter() - start))
        print(f"{name:<32} {best['now']:>9.1f} {best['before']:>9.1f} {best['now'] / best['before']:>6.2f} "
              f"{best['bf16']:>9.1f} {best['bf16'] / best['now']:>6.2f}", flush=True)


if __name__ == "__main__":
    main()
