"""Held-out evaluation rollouts: no autograd graph, both success metrics."""
from __future__ import annotations

import torch

from torchrl_d2r.objectives import make_deterministic_actor
from torchrl_d2r.rl.rollouts import evaluate_policy
from torchrl_d2r.testing.episode_env import EpisodeEnv


def test_evaluate_policy_runs_without_autograd():
    """A trainable policy evaluated mid-training must not build graphs (memory, and time, for every step)."""
    env = EpisodeEnv(max_steps=4, seed=0)
    actor = make_deterministic_actor(env.observation_spec["observation"].shape[-1], env.action_spec, hidden=(8,))
    seen = []

    def record(td):
        seen.append((torch.is_grad_enabled(), td["action"].requires_grad))
        return td

    policy = _Chain(actor, record)
    rates = evaluate_policy(env, policy, 3)
    assert set(rates) == {"success_rate", "success_any_step"} and 0.0 <= rates["success_rate"] <= 1.0
    assert len(seen) == 3 * 4 and not any(grad or requires for grad, requires in seen)
    assert torch.is_grad_enabled()  # restored for the training that follows


class _Chain(torch.nn.Module):
    def __init__(self, actor, hook):
        super().__init__()
        self.actor, self.hook = actor, hook

    def forward(self, td):
        return self.hook(self.actor(td))
