"""Factories of the RLPD recipe (TorchRL sota-implementations layout)."""
from __future__ import annotations

import torch
from torchrl.data import LazyTensorStorage, OfflineToOnlineReplayBuffer, ReplayBuffer
from torchrl.objectives import SoftUpdate

from torchrl_d2r.objectives import (RLPDLoss, make_ensemble_qvalue, make_pixel_encoder, make_tanh_normal_actor,
                                    with_pixel_encoder)
from torchrl_d2r.training import demo_transitions, transition_keys
# The environment factory is shared by both recipes; the recipe imports it from here.
from torchrl_d2r.training import make_recipe_env as make_environment  # noqa: F401


# ====================================================================
# Agent
# --------------------------------------------------------------------

def make_rlpd_agent(cfg, env):
    """SAC actor and Q ensemble on the state vector, or (``env.pixels``) each behind its own DrQ encoder of the
    policy camera (RLPD's pixel agent shares the critic's encoder with the actor under stop-gradient and uses a
    D4PG CNN; here each network owns a DrQ encoder, as in the IBRL recipe)."""
    hidden = tuple(cfg.network.hidden)
    n_act = env.action_spec.shape[-1]
    if not cfg.env.pixels:
        obs_dim = env.observation_spec["observation"].shape[-1]
        actor = make_tanh_normal_actor(obs_dim, env.action_spec, hidden=hidden)
        qnet = make_ensemble_qvalue(obs_dim, n_act, num_heads=cfg.network.num_heads, hidden=hidden)
        return actor, qnet
    size, latent = env.observation_spec["pixels"].shape[-2], cfg.network.latent
    actor = make_tanh_normal_actor(latent, env.action_spec, obs_key="embedding", hidden=hidden,
                                   encoder=make_pixel_encoder(size, latent=latent))
    q_head = make_ensemble_qvalue(latent, n_act, obs_key="embedding", num_heads=cfg.network.num_heads, hidden=hidden)
    qnet = with_pixel_encoder(q_head, size, latent=latent)
    return actor, qnet


def make_loss_module(cfg, env, actor, qnet):
    loss = RLPDLoss(actor, qnet, action_spec=env.action_spec, num_min_qvalue_nets=cfg.network.num_min_heads,
                    backup_entropy=cfg.optim.backup_entropy, alpha_init=cfg.optim.alpha_init)
    loss.make_value_estimator(gamma=cfg.optim.gamma)
    return loss, SoftUpdate(loss, tau=cfg.optim.tau)


def make_optimizers(cfg, loss):
    params = lambda p: p.flatten_keys().values()  # noqa: E731
    return (torch.optim.Adam(params(loss.qvalue_network_params), lr=cfg.optim.lr),
            torch.optim.Adam(params(loss.actor_network_params), lr=cfg.optim.lr),
            torch.optim.Adam([loss.log_alpha], lr=cfg.optim.lr))


# ====================================================================
# Demos and the 50/50 replay buffer
# --------------------------------------------------------------------

def make_replay_buffer(cfg):
    keys = transition_keys(cfg.env.pixels)
    demos = demo_transitions(cfg.demos.path, keys, pixels=cfg.env.pixels, num_demos=cfg.demos.num_demos,
                             terminal_at_end=cfg.demos.terminal_at_end)
    offline = ReplayBuffer(storage=LazyTensorStorage(demos.shape[0]))
    offline.extend(demos)
    rb = OfflineToOnlineReplayBuffer(offline, online_capacity=cfg.replay_buffer.size,
                                     offline_fraction=cfg.optim.offline_fraction, batch_size=cfg.optim.batch_size)
    return keys, rb
