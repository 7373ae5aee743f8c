"""RLPD (Ball et al. 2023) with a chosen reward source: GT, the VLM critic, or a confusion-model critic.

    python recipes/rlpd/rlpd.py demos.path=outputs/demos/metaworld_assembly reward.source=strict

``config.yaml`` is RLPD itself (SAC, 10 LayerNorm heads, UTD 20). ``config_td3.yaml`` is the RLPD the
Demo2Reward paper ran in simulation, the IBRL repository's baseline: IBRL's TD3 agent without the BC policy,
the same 50/50 demo/online batch, n-step 3, UTD 0.5, random warm-up episodes:

    python recipes/rlpd/rlpd.py --config-name config_td3 demos.path=outputs/demos/metaworld_box-close

The loop is the one every recipe shares (:func:`recipes.common.train.train`); RLPD's parts are
:func:`recipes.rlpd.utils.make_agent`'s. Resume a run with ``checkpoint.resume=<its run directory>``.
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the `recipes` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import hydra  # noqa: E402

from recipes.common import register_configs  # noqa: E402
from recipes.common.train import train  # noqa: E402
from recipes.rlpd.utils import make_agent  # noqa: E402


@hydra.main(version_base="1.3", config_path="", config_name="config")
def main(cfg):
    train(cfg, make_agent, name="RLPD")


if __name__ == "__main__":
    register_configs()  # the shared config groups, before hydra composes
    main()
