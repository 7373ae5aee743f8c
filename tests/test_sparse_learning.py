"""Fast learning checks in the paper's RL setting: IBRL and RLPD+BC solve a tiny sparse-reward task.

The task (torchrl_d2r.testing.SparseReachEnv) pays 1 only at the fixed last step, with no early termination, and 3
scripted demos go into the replay as the recipes put them (n-step 3, terminal at the end, 50/50 batches for RLPD). A
broken target, n-step bootstrap, terminal flag, demo flag or actor term fails these: the agent must reach the
goal from unseen starts and its critic must have carried the end reward back to the demos' first step.
"""
from __future__ import annotations

import warnings

import pytest
import torch
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, OfflineToOnlineReplayBuffer, ReplayBuffer, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, RandomPolicy, set_exploration_type
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import BCLoss, SoftUpdate

from torchrl_d2r.objectives import (EnsembleTD3Loss, IBRLActor, IBRLLoss, make_deterministic_actor,
                                    make_ensemble_qvalue)
from torchrl_d2r.rl.transitions import to_training_data, transition_keys
from torchrl_d2r.objectives import optimize_step
from torchrl_d2r.rl.rollouts import evaluate_policy
from torchrl_d2r.testing import SparseReachEnv, scripted_policy

GAMMA, N_STEP, HIDDEN = 0.99, 3, (64, 64)
KEYS = transition_keys(False, n_steps=N_STEP)


@torch.no_grad()
def _episodes(env, policy, n):
    return [env.rollout(env.horizon, policy) for _ in range(n)]


def _transitions(episodes, is_demo=None):
    data = torch.cat([to_training_data(td, KEYS, n_steps=N_STEP, gamma=GAMMA) for td in episodes], 0)
    if is_demo is not None:
        data["is_demo"] = torch.full((*data.shape, 1), is_demo, dtype=torch.bool)
    return data


def _train(loss, policy, rb, env, *, episodes, updates_per_episode, extra_keys=(), after_episode=None):
    updater = SoftUpdate(loss, tau=0.05)
    optims = [torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), lr=1e-3),
              torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=1e-3)]
    for _ in range(episodes):
        with set_exploration_type(ExplorationType.RANDOM):
            rb.extend(_transitions(_episodes(env, policy, 1), *extra_keys))
        for _ in range(updates_per_episode):
            optimize_step(loss, rb.sample(), optims, updater)
        if after_episode is not None:
            after_episode()


class _evaluator:
    """Called after every training episode: 20 held-out episodes after the 20th, 30th and 40th."""

    def __init__(self, env, policy) -> None:
        self.env, self.policy, self.episodes, self.rates = env, policy, 0, []

    def __call__(self) -> None:
        self.episodes += 1
        if self.episodes in (20, 30, 40):
            self.rates.append(evaluate_policy(self.env, self.policy, 20)["success_rate"])


def _demo_value(loss, demos):
    """Mean over heads of Q(s_0, a_0) on the demos' first transitions, and the true discounted return there."""
    first = demos[torch.arange(0, demos.shape[0], SparseReachEnv().horizon)]
    with torch.no_grad():
        q = loss._q(first, first["action"], loss.qvalue_network_params).mean(-1)
    return q.mean().item(), GAMMA ** (SparseReachEnv().horizon - 1)


@pytest.fixture(scope="module")
def demo_episodes():
    return _episodes(SparseReachEnv(seed=100), scripted_policy(), 3)


def test_the_task_is_sparse_and_the_demos_solve_it(demo_episodes):
    env = SparseReachEnv(seed=5)
    assert evaluate_policy(env, scripted_policy(), 10)["success_rate"] == 1.0
    assert evaluate_policy(env, RandomPolicy(env.action_spec), 20)["success_rate"] <= 0.1
    for td in demo_episodes:
        assert td["next", "reward"][:-1].sum() == 0 and td["next", "reward"][-1].item() == 1.0


@pytest.mark.slow
def test_rlpd_bc_solves_the_sparse_task(demo_episodes):
    torch.manual_seed(0)
    env, eval_env = SparseReachEnv(seed=1), SparseReachEnv(seed=2)
    spec = env.action_spec
    actor = make_deterministic_actor(3, spec, hidden=HIDDEN, init="orthogonal")
    qnet = make_ensemble_qvalue(3, 2, num_heads=2, hidden=HIDDEN, init="orthogonal")
    loss = EnsembleTD3Loss(actor, qnet, action_spec=spec, actor_clamp="straight_through", bc_coef=0.1)
    loss.make_value_estimator(gamma=GAMMA)
    demos = _transitions(demo_episodes, True)
    offline = ReplayBuffer(storage=LazyTensorStorage(demos.shape[0]))
    offline.extend(demos)
    rb = OfflineToOnlineReplayBuffer(offline, online_capacity=5000, offline_fraction=0.5, batch_size=64)
    rb.extend(_transitions(_episodes(env, RandomPolicy(spec), 10), False))  # RLPD's random warm-up
    policy = TensorDictSequential(actor, AdditiveGaussianModule(spec, sigma_init=0.1, sigma_end=0.1))
    evals = _evaluator(eval_env, actor)
    _train(loss, policy, rb, env, episodes=40, updates_per_episode=25, extra_keys=(False,), after_episode=evals)
    # measured 2026-12-16, seeds 0-2: >= 0.9 from episode 20 on (one dip to 0.7 at 40); TD3 without the BC
    # term stayed at 0 in one of the three
    assert sum(evals.rates) / len(evals.rates) >= 0.8, evals.rates
    q, ret = _demo_value(loss, demos)
    assert 0.5 * ret < q < 1.2, f"Q(s0, a_demo)={q:.2f}: the end reward did not propagate to the start ({ret:.2f})"


@pytest.mark.slow
def test_ibrl_solves_the_sparse_task(demo_episodes):
    torch.manual_seed(0)
    env, eval_env = SparseReachEnv(seed=1), SparseReachEnv(seed=2)
    spec = env.action_spec
    actor = make_deterministic_actor(3, spec, hidden=HIDDEN)
    bc = make_deterministic_actor(3, spec, hidden=HIDDEN)
    demos = _transitions(demo_episodes)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The name target_actor_network_params wasn't part of")
        bc_loss = BCLoss(bc)
    opt = torch.optim.Adam(bc.parameters(), lr=1e-3)
    for _ in range(300):
        out = bc_loss(demos.select("observation", "action"))["loss_bc"]
        opt.zero_grad()
        out.backward()
        opt.step()
    bc.requires_grad_(False)
    qnet = make_ensemble_qvalue(3, 2, num_heads=4, hidden=HIDDEN)
    loss = IBRLLoss(actor, qnet, bc, action_spec=spec, num_min_qvalue_nets=2).make_value_estimator(gamma=GAMMA)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(5000), batch_size=64)
    rb.extend(demos)
    policy = IBRLActor(loss, exploration_noise=0.1)
    rb.extend(_transitions(_episodes(env, bc, 5)))  # IBRL's BC warm-up
    evals = _evaluator(eval_env, policy)
    _train(loss, policy, rb, env, episodes=40, updates_per_episode=25, after_episode=evals)
    assert sum(evals.rates) / len(evals.rates) >= 0.8, evals.rates
    q, ret = _demo_value(loss, demos)
    assert 0.5 * ret < q < 1.2, f"Q(s0, a_demo)={q:.2f}: the end reward did not propagate to the start ({ret:.2f})"
