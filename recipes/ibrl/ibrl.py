"""IBRL (Hu et al. 2024) with a chosen reward source: GT, the VLM critic, or a confusion-model critic.

    python recipes/ibrl/ibrl.py demos.path=outputs/demos/metaworld_assembly reward.source=premature

The loop is the one every recipe shares (:func:`recipes.common.train.train`); IBRL's parts are
:func:`recipes.ibrl.utils.make_agent`'s. Resume a run with ``checkpoint.resume=<its run directory>``.
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the `recipes` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import hydra  # noqa: E402

from recipes.common import register_configs  # noqa: E402
from recipes.common.train import train  # noqa: E402
from recipes.ibrl.utils import make_agent  # noqa: E402


@hydra.main(version_base="1.3", config_path="", config_name="config")
def main(cfg):
    train(cfg, make_agent, name="IBRL")


if __name__ == "__main__":
    register_configs()  # the shared config groups, before hydra composes
    main()
