"""RLPD (Ball et al. 2023) with a chosen reward source: GT, the VLM critic, or a confusion-model critic.

    python recipes/rlpd/rlpd.py demos.path=outputs/demos/metaworld_assembly reward.source=strict
"""
from __future__ import annotations

import time

import hydra
from torchrl.collectors import Collector

from torchrl_d2r.training import (EpisodeLog, augment_pixels, batch_metrics, evaluate_success, finish_run,
                                  log_metrics, reward_monitor, start_run, to_training_data)
from utils import make_environment, make_loss_module, make_optimizers, make_replay_buffer, make_rlpd_agent


@hydra.main(version_base="1.3", config_path="", config_name="config")
def main(cfg):
    run_dir, logger = start_run(cfg, "RLPD")

    env, eval_env = make_environment(cfg), make_environment(cfg, train=False)
    actor, qnet = make_rlpd_agent(cfg, env)
    loss, updater = make_loss_module(cfg, env, actor, qnet)
    critic_optim, actor_optim, alpha_optim = make_optimizers(cfg, loss)
    keys, rb = make_replay_buffer(cfg)
    episodes = EpisodeLog(run_dir / "episodes.jsonl")
    monitor = reward_monitor(env)
    collector = Collector(env, actor, frames_per_batch=cfg.collector.frames_per_batch,
                          total_frames=cfg.collector.total_frames, init_random_frames=cfg.collector.init_random_frames)
    frames, next_eval, start, last_eval = 0, 0, time.perf_counter(), None
    for batch in collector:
        frames += batch.numel()
        episodes.write(batch, frames)
        rb.extend(to_training_data(batch, keys, terminal_at_end=cfg.demos.terminal_at_end))
        metrics = {}
        for _ in range(cfg.optim.updates_per_batch):
            out = loss(augment_pixels(rb.sample()))
            for opt in (critic_optim, actor_optim, alpha_optim):
                opt.zero_grad()
            # each loss reaches only its own parameters, so one backward serves all three optimizers
            (out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]).backward()
            for opt in (critic_optim, actor_optim, alpha_optim):
                opt.step()
            updater.step()
            metrics = {"train/q_loss": out["loss_qvalue"].item(), "train/actor_loss": out["loss_actor"].item(),
                       "train/alpha": out["alpha"].item(), "train/entropy": out["entropy"].item()}
        metrics.update(batch_metrics(batch, monitor))
        metrics["time/elapsed"] = time.perf_counter() - start
        if frames >= next_eval:
            metrics["eval/success_rate"] = last_eval = evaluate_success(eval_env, actor, cfg.eval.episodes)
            next_eval += cfg.eval.every_frames
        log_metrics(logger, metrics, frames)
    collector.shutdown()
    checkpoint = {"actor": loss.actor_network_params.state_dict(), "qvalue": loss.qvalue_network_params.state_dict(),
                  "log_alpha": loss.log_alpha.detach()}
    finish_run(run_dir, checkpoint, frames=frames, monitor=monitor, last_eval=last_eval)
    eval_env.close(raise_if_closed=False)


if __name__ == "__main__":
    main()
