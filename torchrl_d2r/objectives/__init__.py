"""IBRL, RLPD and ensemble TD3 as TorchRL loss modules, the IBRL acting rule, network factories (actors and
Q-value networks), and one gradient update of a loss."""
from __future__ import annotations

from torchrl_d2r.objectives.ibrl import IBRLActor, IBRLLoss
from torchrl_d2r.objectives.rlpd import RLPDLoss
from torchrl_d2r.objectives.td3 import EnsembleTD3Loss
from torchrl_d2r.objectives.networks import (
    DrQEncoder,
    EnsembleQMLP,
    RandomShift,
    make_deterministic_actor,
    make_ensemble_qvalue,
    make_pixel_encoder,
    make_tanh_normal_actor,
    with_pixel_encoder,
)
from torchrl_d2r.objectives.update import augment_pixels, make_adam, optimize_step

__all__ = [
    "DrQEncoder",
    "EnsembleQMLP",
    "EnsembleTD3Loss",
    "IBRLActor",
    "IBRLLoss",
    "RLPDLoss",
    "RandomShift",
    "augment_pixels",
    "make_adam",
    "make_deterministic_actor",
    "make_ensemble_qvalue",
    "make_pixel_encoder",
    "make_tanh_normal_actor",
    "optimize_step",
    "with_pixel_encoder",
]
