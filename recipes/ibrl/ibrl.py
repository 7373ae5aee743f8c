"""IBRL (Hu et al. 2024) with a chosen reward source: GT, the VLM critic, or a confusion-model critic.

    python recipes/ibrl/ibrl.py demos.path=outputs/demos/metaworld_assembly reward.source=premature
"""
from __future__ import annotations

import time

import hydra
from tqdm import tqdm

from torchrl_d2r.training import (EpisodeLog, augment_pixels, batch_metrics, evaluate_policy, finish_run,
                                  log_metrics, optimize_step, recipe_device, reward_monitor, start_run)
from utils import (make_collector, make_demo_data, make_environment, make_ibrl_agent, make_loss_module,
                   make_optimizers, make_policy, make_transitions, make_replay_buffer, pretrain_bc, warm_up_with_bc)


@hydra.main(version_base="1.3", config_path="", config_name="config")
def main(cfg):  # noqa: C901
    run_dir, logger = start_run(cfg, "IBRL")
    device = recipe_device(cfg)

    env, eval_env = make_environment(cfg), make_environment(cfg, train=False)
    keys, demos = make_demo_data(cfg, env)
    actor, bc, qnet = make_ibrl_agent(cfg, env)
    bc_loss = pretrain_bc(cfg, bc, demos)
    loss, updater = make_loss_module(cfg, env, actor, bc, qnet)
    policy = make_policy(cfg, loss)
    critic_optim, actor_optim = make_optimizers(cfg, loss)
    rb = make_replay_buffer(cfg, demos)
    episodes = EpisodeLog(run_dir / "episodes.jsonl")
    warmup = warm_up_with_bc(cfg, env, bc, rb, keys, episodes)  # before the collector resets the env
    monitor = reward_monitor(env)
    collector = make_collector(cfg, env, policy)
    log_metrics(logger, {"train/bc_loss": bc_loss, "train/bc_warmup_gt_success": warmup}, 0)
    frames, next_eval, start, last_eval = 0, 0, time.perf_counter(), None
    pbar = tqdm(total=cfg.collector.total_frames, desc=f"IBRL {cfg.env.task} ({cfg.reward.source})", unit="frame")
    for batch in collector:
        frames += batch.numel()
        pbar.update(batch.numel())
        episodes.write(batch, frames)
        rb.extend(make_transitions(cfg, batch, keys))
        metrics = {}
        for _ in range(cfg.optim.updates_per_batch):
            out = optimize_step(loss, augment_pixels(rb.sample().to(device)), (critic_optim, actor_optim), updater)
            metrics = {"train/q_loss": out["loss_qvalue"].item(), "train/actor_loss": out["loss_actor"].item(),
                       "train/bc_action_chosen_target": out["bc_action_chosen"].item()}
        metrics.update(batch_metrics(batch, monitor))
        metrics["train/bc_action_chosen_acting"] = float(batch["ibrl_bc_chosen"].float().mean())
        metrics["time/elapsed"] = time.perf_counter() - start
        if frames >= next_eval:
            last_eval = evaluate_policy(eval_env, policy, cfg.eval.episodes)
            metrics.update({f"eval/{k}": v for k, v in last_eval.items()})
            next_eval += cfg.eval.every_frames
            pbar.set_postfix(eval_success=last_eval["success_rate"])
        log_metrics(logger, metrics, frames)
    pbar.close()
    collector.shutdown()
    checkpoint = {"actor": loss.actor_network_params.state_dict(), "qvalue": loss.qvalue_network_params.state_dict(),
                  "bc": bc.state_dict()}
    finish_run(run_dir, checkpoint, frames=frames, monitor=monitor, last_eval=last_eval)
    eval_env.close(raise_if_closed=False)


if __name__ == "__main__":
    main()
