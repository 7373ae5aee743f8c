"""Demo2Reward: optimizing the critic's instruction on demonstrations."""
from __future__ import annotations

from torchrl_d2r.optim.demo2reward import (BEST_JSON, Demo2RewardOptimizer, OptimizationResult, OptimizerSettings,
                                           RunResult, read_best_instruction)
from torchrl_d2r.optim.evaluate import Evaluation, SplitEvaluations, evaluate_instruction, evaluate_splits
from torchrl_d2r.optim.objective import Confusion, objective
from torchrl_d2r.optim.prompts import build_meta_query, meta_critic_system_prompt, parse_meta_answer

__all__ = [
    "BEST_JSON",
    "Confusion",
    "Demo2RewardOptimizer",
    "Evaluation",
    "OptimizationResult",
    "OptimizerSettings",
    "RunResult",
    "build_meta_query",
    "evaluate_instruction",
    "evaluate_splits",
    "SplitEvaluations",
    "meta_critic_system_prompt",
    "objective",
    "parse_meta_answer",
    "read_best_instruction",
]
