"""Factories of the IBRL recipe (TorchRL sota-implementations layout): :func:`make_agent` builds what
:func:`recipes.common.train.train` trains; the env, demo, collector and transition factories are shared
(:mod:`recipes.common.utils`)."""
from __future__ import annotations

import warnings

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import BCLoss, SoftUpdate, group_optimizers

from recipes.common.train import Agent
from recipes.common.utils import make_demo_data, make_transitions, recipe_device
from torchrl_d2r.objectives import (IBRLActor, IBRLLoss, make_deterministic_actor, make_ensemble_qvalue,
                                    with_pixel_encoder)
from torchrl_d2r.objectives.update import augment_pixels, make_adam
from torchrl_d2r.rl.rollouts import warm_up

# loss output -> logged scalar (the mean over a batch's updates)
LOGGED = {"loss_qvalue": "train/q_loss", "loss_actor": "train/actor_loss",
          "bc_action_chosen": "train/bc_action_chosen_target"}


def make_agent(cfg, env, episode_log, *, fresh: bool = True) -> Agent:
    """IBRL's agent for :func:`~recipes.common.train.train`: the demos, the BC policy pre-trained on them
    (``fresh`` only), actor and Q ensemble, IBRL's loss and acting rule, one optimizer, the replay buffer with
    the demos and (``fresh`` only) ``bc.warmup_episodes`` BC episodes."""
    keys, demos = make_demo_data(cfg, env)
    actor, bc, qnet = make_ibrl_agent(cfg, env)
    bc_loss = pretrain_bc(cfg, bc, demos) if fresh else None
    loss, updater = make_loss_module(cfg, env, actor, bc, qnet)
    policy = make_policy(cfg, loss)
    optimizer = make_optimizer(cfg, loss)
    rb = make_replay_buffer(cfg, demos)
    initial = {}
    if fresh:
        warmup = warm_up_with_bc(cfg, env, bc, rb, keys, episode_log)  # before the collector resets the env
        initial = {"train/bc_loss": bc_loss, "train/bc_warmup_gt_success": warmup}
    return Agent(loss=loss, updater=updater, optimizer=optimizer, replay_buffer=rb, policy=policy,
                 eval_policy=policy, to_transitions=lambda td: make_transitions(cfg, td, keys), logged=LOGGED,
                 export=lambda: {"actor": loss.actor_network_params.state_dict(),
                                 "qvalue": loss.qvalue_network_params.state_dict(), "bc": bc.state_dict()},
                 initial_metrics=initial,
                 batch_metrics=lambda batch: {
                     "train/bc_action_chosen_acting": float(batch["ibrl_bc_chosen"].float().mean())})


# ====================================================================
# Agent
# --------------------------------------------------------------------

def make_ibrl_agent(cfg, env):
    """Actor, BC policy and Q ensemble on the state vector, or (``env.pixels``) each behind its own DrQ encoder
    of the policy camera (IBRL's MetaWorld pixel agent). All three on
    :func:`~recipes.common.utils.recipe_device`."""
    device = recipe_device(cfg)
    return tuple(net.to(device) for net in _ibrl_networks(cfg, env))


def _ibrl_networks(cfg, env):
    spec = env.action_spec
    hidden = tuple(cfg.network.hidden)
    if not cfg.env.pixels:
        obs_dim = env.observation_spec["observation"].shape[-1]
        actor = make_deterministic_actor(obs_dim, spec, hidden=hidden)
        bc = make_deterministic_actor(obs_dim, spec, hidden=hidden)
        qnet = make_ensemble_qvalue(obs_dim, spec.shape[-1], num_heads=cfg.network.num_heads, hidden=hidden)
        return actor, bc, qnet
    size, latent = env.observation_spec["pixels"].shape[-2], cfg.network.latent
    actor = with_pixel_encoder(make_deterministic_actor(latent, spec, obs_key="embedding", hidden=hidden), size,
                               latent=latent)
    bc = with_pixel_encoder(make_deterministic_actor(latent, spec, obs_key="embedding", hidden=hidden), size,
                            latent=latent)
    q_head = make_ensemble_qvalue(latent, spec.shape[-1], obs_key="embedding", num_heads=cfg.network.num_heads,
                                  hidden=hidden)
    qnet = with_pixel_encoder(q_head, size, latent=latent)
    return actor, bc, qnet


def make_loss_module(cfg, env, actor, bc, qnet):
    loss = IBRLLoss(actor, qnet, bc, action_spec=env.action_spec, num_min_qvalue_nets=cfg.network.num_min_heads,
                    policy_noise=cfg.optim.policy_noise, noise_clip=cfg.optim.noise_clip)
    loss.make_value_estimator(gamma=cfg.optim.gamma)
    loss.to(recipe_device(cfg))  # the networks are there already; this moves the loss's own buffers
    return loss, SoftUpdate(loss, tau=cfg.optim.tau)


def make_policy(cfg, loss):
    return IBRLActor(loss, mode=cfg.optim.actor_mode, exploration_noise=cfg.optim.exploration_noise)


def make_optimizer(cfg, loss):
    """One Adam over the Q-network's and the actor's parameters, a param group each
    (``torchrl.objectives.group_optimizers``)."""
    qvalue = make_adam(loss.qvalue_network_params.flatten_keys().values(), lr=cfg.optim.lr)
    actor = make_adam(loss.actor_network_params.flatten_keys().values(), lr=cfg.optim.lr)
    return group_optimizers(qvalue, actor)


# ====================================================================
# Demos, BC pre-training, replay buffer
# --------------------------------------------------------------------

def pretrain_bc(cfg, bc, demos):
    """IBRL's imitation policy: torchrl's BCLoss (MSE for a deterministic actor) on the demos."""
    bc.requires_grad_(True)
    with warnings.catch_warnings():
        # torchrl 0.14.1's own BCLoss registers ``target_actor_network_params`` without annotating it, so
        # every construction warns about torchrl's class, not ours.
        warnings.filterwarnings("ignore", message="The name target_actor_network_params wasn't part of")
        loss = BCLoss(bc)
    optim = make_adam(bc.parameters(), lr=cfg.bc.lr)
    n, device = demos.shape[0], recipe_device(cfg)
    value = float("nan")
    for _ in range(cfg.bc.steps):
        batch = augment_pixels(demos[torch.randint(0, n, (min(cfg.bc.batch_size, n),))].to(device))
        out = loss(batch.select(*bc.in_keys, "action"))["loss_bc"]
        optim.zero_grad()
        out.backward()
        optim.step()
        value = float(out.detach())
    bc.requires_grad_(False)
    return value


def make_replay_buffer(cfg, demos):
    """IBRL keeps the demos in its RL replay buffer."""
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.replay_buffer.size), batch_size=cfg.optim.batch_size)
    rb.extend(demos)
    return rb


def warm_up_with_bc(cfg, env, bc, rb, keys, episode_log) -> float:
    """IBRL's warm-up: ``bc.warmup_episodes`` episodes of the BC policy go into the replay buffer before RL,
    with the reward source's rewards (logged in ``episode_log``). Returns their GT success rate."""
    return warm_up(env, bc, cfg.bc.warmup_episodes, rb, lambda td: make_transitions(cfg, td, keys), episode_log)
