"""IBRL, RLPD and ensemble TD3 as TorchRL loss modules, the IBRL acting rule, and network factories."""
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

__all__ = [
    "DrQEncoder",
    "EnsembleQMLP",
    "EnsembleTD3Loss",
    "IBRLActor",
    "IBRLLoss",
    "RLPDLoss",
    "RandomShift",
    "make_deterministic_actor",
    "make_ensemble_qvalue",
    "make_pixel_encoder",
    "make_tanh_normal_actor",
    "with_pixel_encoder",
]
