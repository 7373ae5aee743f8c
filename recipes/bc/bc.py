"""Behaviour cloning alone on the demos (no reward, no environment interaction): the reward-free baseline that
says how much of an RL cell's success the demos give by themselves.

    python recipes/bc/bc.py demos.path=outputs/demos/metaworld_drawer-open env.seed=0
    python recipes/bc/bc.py --config-name config_rlpd_actor demos.path=... bc.steps=7500 eval.total_frames=15000

It writes what the RL recipes write (``summary.json``, an empty ``episodes.jsonl``, the logger's
``eval/success_rate`` and ``eval/success_any_step``, ``checkpoint.pt`` with the policy), so that
``recipes/experiments/reward_hacking.py`` runs and records it as a cell (``--algos bc_ibrl bc_rlpd_actor``).
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the `recipes` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import hydra  # noqa: E402

from recipes.common import register_configs  # noqa: E402
from recipes.bc.utils import train_bc  # noqa: E402


@hydra.main(version_base="1.3", config_path="", config_name="config")
def main(cfg):
    train_bc(cfg)


if __name__ == "__main__":
    register_configs()  # the shared config groups, before hydra composes
    main()
