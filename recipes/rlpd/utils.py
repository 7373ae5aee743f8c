"""Factories of the RLPD recipe (TorchRL sota-implementations layout): :func:`make_agent` builds what
:func:`recipes.common.train.train` trains; the env, demo, collector and transition factories are shared
(:mod:`recipes.common.utils`)."""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictSequential
from torchrl.data import OfflineToOnlineReplayBuffer, ReplayBuffer, TensorStorage
from torchrl.envs.utils import RandomPolicy
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate, group_optimizers

from recipes.common import utils as common
from recipes.common.train import Agent
from recipes.common.utils import recipe_device
from torchrl_d2r.objectives import (EnsembleTD3Loss, RLPDLoss, make_adam, make_deterministic_actor,
                                    make_ensemble_qvalue, make_pixel_encoder, make_tanh_normal_actor,
                                    with_pixel_encoder)
from torchrl_d2r.rl.rollouts import warm_up

AGENTS = ("sac", "td3")


def make_agent(cfg, env, episode_log, *, fresh: bool = True) -> Agent:
    """RLPD's agent for :func:`~recipes.common.train.train`: actor and Q ensemble (``cfg.agent``: SAC or the IBRL
    repo's TD3), the loss, one optimizer, the 50/50 demo/online buffer and (``fresh`` only)
    ``collector.warmup_episodes`` uniform-random episodes in its online half."""
    actor, qnet = make_rlpd_agent(cfg, env)
    loss, updater = make_loss_module(cfg, env, actor, qnet)
    policy = make_policy(cfg, env, actor)
    optimizer = make_optimizer(cfg, loss)
    keys, rb = make_replay_buffer(cfg, env)
    initial = {}
    if fresh:
        warmup = warm_up_randomly(cfg, env, rb, keys, episode_log)  # before the collector resets the env
        if cfg.collector.warmup_episodes:
            initial = {"train/warmup_gt_success": warmup}

    def export():
        out = {"actor": loss.actor_network_params.state_dict(), "qvalue": loss.qvalue_network_params.state_dict()}
        if cfg.agent == "sac":
            out["log_alpha"] = loss.log_alpha.detach()
        return out

    return Agent(loss=loss, updater=updater, optimizer=optimizer, replay_buffer=rb, policy=policy,
                 eval_policy=actor, to_transitions=lambda td: make_transitions(cfg, td, keys), logged=LOGGED,
                 export=export, initial_metrics=initial)


# ====================================================================
# Agent
# --------------------------------------------------------------------

def make_rlpd_agent(cfg, env):
    """The actor (SAC: tanh-normal; td3: deterministic) and the Q ensemble on the state vector, or
    (``env.pixels``) each behind its own DrQ encoder of the policy camera (RLPD's pixel agent shares the
    Q-network's encoder with the actor under stop-gradient and uses a D4PG CNN; here each network owns a DrQ
    encoder, as in the IBRL recipe). Both on :func:`~recipes.common.utils.recipe_device`."""
    device = recipe_device(cfg)
    actor, qnet = _rlpd_networks(cfg, env)
    return actor.to(device), qnet.to(device)


def _rlpd_networks(cfg, env):
    if cfg.agent not in AGENTS:
        raise ValueError(f"agent={cfg.agent!r}: use one of {AGENTS} (sac: RLPD's SAC; td3: the IBRL repo's "
                         "RLPD baseline, recipes/rlpd/config_td3.yaml).")
    if cfg.agent == "sac" and cfg.optim.bc_coef:
        raise ValueError(f"optim.bc_coef={cfg.optim.bc_coef}: the imitation term is implemented for the TD3 "
                         "agent (--config-name config_td3_bc); set optim.bc_coef=0 for SAC.")
    hidden = tuple(cfg.network.hidden)
    n_act = env.action_spec.shape[-1]
    init = cfg.network.init

    def actor_on(dim, **kw):
        if cfg.agent == "sac":
            return make_tanh_normal_actor(dim, env.action_spec, hidden=hidden, **kw)
        return make_deterministic_actor(dim, env.action_spec, hidden=hidden, init=init, **kw)

    if not cfg.env.pixels:
        obs_dim = env.observation_spec["observation"].shape[-1]
        return actor_on(obs_dim), make_ensemble_qvalue(obs_dim, n_act, num_heads=cfg.network.num_heads,
                                                       hidden=hidden, init=init)
    size, latent = env.observation_spec["pixels"].shape[-2], cfg.network.latent
    if cfg.agent == "sac":
        actor = actor_on(latent, obs_key="embedding", encoder=make_pixel_encoder(size, latent=latent))
    else:
        actor = with_pixel_encoder(actor_on(latent, obs_key="embedding"), size, latent=latent)
    q_head = make_ensemble_qvalue(latent, n_act, obs_key="embedding", num_heads=cfg.network.num_heads, hidden=hidden,
                                  init=init)
    return actor, with_pixel_encoder(q_head, size, latent=latent)


def make_loss_module(cfg, env, actor, qnet):
    if cfg.agent == "sac":
        loss = RLPDLoss(actor, qnet, action_spec=env.action_spec, num_min_qvalue_nets=cfg.network.num_min_heads,
                        backup_entropy=cfg.optim.backup_entropy, alpha_init=cfg.optim.alpha_init)
    else:
        loss = EnsembleTD3Loss(actor, qnet, action_spec=env.action_spec, num_min_qvalue_nets=cfg.network.num_min_heads,
                               policy_noise=cfg.optim.policy_noise, noise_clip=cfg.optim.noise_clip,
                               actor_clamp=cfg.optim.actor_clamp, bc_coef=cfg.optim.bc_coef,
                               actor_q_norm=cfg.optim.actor_q_norm)
    loss.make_value_estimator(gamma=cfg.optim.gamma)
    loss.to(recipe_device(cfg))  # the networks are there already; this moves the loss's own buffers
    return loss, SoftUpdate(loss, tau=cfg.optim.tau)


def make_policy(cfg, env, actor):
    """The collector's policy: SAC samples from its actor; td3 adds IBRL's constant Gaussian exploration noise
    (torchrl's AdditiveGaussianModule, off under deterministic evaluation)."""
    if cfg.agent == "sac":
        return actor
    sigma = cfg.optim.exploration_noise
    device = recipe_device(cfg)
    noise = AdditiveGaussianModule(env.action_spec.to(device), sigma_init=sigma, sigma_end=sigma,
                                   device=device)
    return TensorDictSequential(actor, noise)


def make_optimizer(cfg, loss):
    """One Adam with a param group per network (and SAC's temperature): ``torchrl.objectives.group_optimizers``."""
    params = lambda p: p.flatten_keys().values()  # noqa: E731
    optims = [make_adam(params(loss.qvalue_network_params), lr=cfg.optim.lr),
              make_adam(params(loss.actor_network_params), lr=cfg.optim.lr)]
    if cfg.agent == "sac":
        optims.append(make_adam([loss.log_alpha], lr=cfg.optim.lr))
    return group_optimizers(*optims)


# loss output -> logged scalar (the mean over a batch's updates); the ones a loss does not write are skipped
LOGGED = {"loss_qvalue": "train/q_loss", "loss_actor": "train/actor_loss", "loss_actor_bc": "train/actor_bc_loss",
          "alpha": "train/alpha", "entropy": "train/entropy"}


# ====================================================================
# Demos and the 50/50 replay buffer
# --------------------------------------------------------------------

def make_transitions(cfg, td, keys):
    """Whole collected episodes -> online buffer transitions, flagged ``is_demo=False`` (the flag the RLPD+BC
    actor term reads; the demos carry True)."""
    data = common.make_transitions(cfg, td, keys)
    data["is_demo"] = torch.zeros(*data.shape, 1, dtype=torch.bool)
    return data


def make_replay_buffer(cfg, env):
    keys, demos = common.make_demo_data(cfg, env)
    demos["is_demo"] = torch.ones(*demos.shape, 1, dtype=torch.bool)
    offline = ReplayBuffer(storage=TensorStorage(demos))  # the demo transitions are the storage (no copy)
    rb = OfflineToOnlineReplayBuffer(offline, online_capacity=cfg.replay_buffer.size,
                                     offline_fraction=cfg.optim.offline_fraction, batch_size=cfg.optim.batch_size)
    return keys, rb


def warm_up_randomly(cfg, env, rb, keys, episode_log) -> float:
    """The IBRL repo's warm-up without a BC policy: ``collector.warmup_episodes`` episodes of uniform random
    actions into the online buffer before RL. Returns their GT success rate."""
    return warm_up(env, RandomPolicy(env.action_spec), cfg.collector.warmup_episodes, rb,
                   lambda td: make_transitions(cfg, td, keys), episode_log)
