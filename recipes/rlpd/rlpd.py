"""RLPD (Ball et al. 2023) with a chosen reward source: GT, the VLM critic, or a confusion-model critic.

    python recipes/rlpd/rlpd.py demos.path=outputs/demos/metaworld_assembly reward.source=strict

``config.yaml`` is RLPD itself (SAC, 10 LayerNorm heads, UTD 20). ``config_td3.yaml`` is the RLPD the
Demo2Reward paper ran in simulation, the IBRL repository's baseline: IBRL's TD3 agent without the BC policy,
the same 50/50 demo/online batch, n-step 3, UTD 0.5, random warm-up episodes:

    python recipes/rlpd/rlpd.py --config-name config_td3 demos.path=outputs/demos/metaworld_box-close
"""
from __future__ import annotations

import time

import hydra
from tqdm import tqdm

from torchrl_d2r.training import (EpisodeLog, augment_pixels, batch_metrics, evaluate_policy, finish_run,
                                  log_metrics, optimize_step, recipe_device, reward_monitor, start_run)
from utils import (make_collector, make_environment, make_loss_module, make_optimizers, make_policy, make_replay_buffer,
                   make_rlpd_agent, make_transitions, train_metrics, warm_up_randomly)


@hydra.main(version_base="1.3", config_path="", config_name="config")
def main(cfg):
    run_dir, logger = start_run(cfg, "RLPD")
    device = recipe_device(cfg)

    env, eval_env = make_environment(cfg), make_environment(cfg, train=False)
    actor, qnet = make_rlpd_agent(cfg, env)
    loss, updater = make_loss_module(cfg, env, actor, qnet)
    policy = make_policy(cfg, env, actor)
    optimizers = make_optimizers(cfg, loss)
    keys, rb = make_replay_buffer(cfg, env)
    episodes = EpisodeLog(run_dir / "episodes.jsonl")
    warmup = warm_up_randomly(cfg, env, rb, keys, episodes)  # before the collector resets the env
    monitor = reward_monitor(env)
    collector = make_collector(cfg, env, policy)
    if cfg.collector.warmup_episodes:
        log_metrics(logger, {"train/warmup_gt_success": warmup}, 0)
    frames, next_eval, start, last_eval = 0, 0, time.perf_counter(), None
    pbar = tqdm(total=cfg.collector.total_frames, desc=f"RLPD {cfg.env.task} ({cfg.reward.source})", unit="frame")
    for batch in collector:
        frames += batch.numel()
        pbar.update(batch.numel())
        episodes.write(batch, frames)
        rb.extend(make_transitions(cfg, batch, keys))
        metrics = {}
        for _ in range(cfg.optim.updates_per_batch):
            out = optimize_step(loss, augment_pixels(rb.sample().to(device)), optimizers, updater)
            metrics = train_metrics(out)
        metrics.update(batch_metrics(batch, monitor))
        metrics["time/elapsed"] = time.perf_counter() - start
        if frames >= next_eval:
            last_eval = evaluate_policy(eval_env, actor, cfg.eval.episodes)
            metrics.update({f"eval/{k}": v for k, v in last_eval.items()})
            next_eval += cfg.eval.every_frames
            pbar.set_postfix(eval_success=last_eval["success_rate"])
        log_metrics(logger, metrics, frames)
    pbar.close()
    collector.shutdown()
    checkpoint = {"actor": loss.actor_network_params.state_dict(), "qvalue": loss.qvalue_network_params.state_dict()}
    if cfg.agent == "sac":
        checkpoint["log_alpha"] = loss.log_alpha.detach()
    finish_run(run_dir, checkpoint, frames=frames, monitor=monitor, last_eval=last_eval)
    eval_env.close(raise_if_closed=False)


if __name__ == "__main__":
    main()
