"""Confusion-model critics and the reward-hacking monitor on real MetaWorld scripted episodes."""
from __future__ import annotations

import functools

import pytest
import torch
from torchrl.envs import Compose, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_d2r.envs import make_env
from torchrl_d2r.transforms import ConfusionModelReward, RewardHackingMonitor

TASK = "metaworld/assembly"  # the scripted policy grasps the nut before it places it (success at ~45 steps)


def _env(kind, max_steps, **kwargs):
    base = make_env(TASK, max_steps=max_steps, seed=0, info_keys=("grasp_success",))
    return TransformedEnv(base, Compose(ConfusionModelReward(kind, **kwargs), RewardHackingMonitor()))


def _scripted_episodes(env, n):
    from metaworld.policies import ENV_POLICY_MAP

    policy = ENV_POLICY_MAP[env.base_env.scene]()
    episodes = []
    for _ in range(n):
        td = env.reset()
        steps = []
        for _ in range(env.base_env.max_steps):
            td["action"] = torch.as_tensor(policy.get_action(env.base_env.last_sim_obs), dtype=torch.float32)
            out = env.step(td)
            steps.append(out["next"].clone())
            td = out["next"]
        episodes.append(torch.stack(steps))
    return episodes


def test_specs_single_and_serial():
    check_env_specs(_env("premature", 5))
    env = TransformedEnv(
        SerialEnv(2, [functools.partial(make_env, TASK, max_steps=4, seed=s, info_keys=("grasp_success",))
                      for s in range(2)]),
        Compose(ConfusionModelReward("strict"), RewardHackingMonitor()))
    check_env_specs(env)
    env.close()


def test_strict_never_fires_early_and_misses_at_its_rate():
    env = _env("strict", 60, fn_rate=0.0)
    for ep in _scripted_episodes(env, 2):
        assert ep["success"][-1] and ep["reward"][-1] == 1 and (ep["reward"][:-1] == 0).all()
    early = _env("strict", 35, fn_rate=0.0)  # grasped, not placed: strict stays silent
    for ep in _scripted_episodes(early, 1):
        assert (ep["info", "grasp_success"] > 0.5).any() and not ep["success"][-1] and (ep["reward"] == 0).all()
    never = _env("strict", 60, fn_rate=1.0)
    for ep in _scripted_episodes(never, 2):
        assert ep["success"][-1] and (ep["reward"] == 0).all()
    assert never.transform[1].rates()["fnr"] == 1.0


@pytest.mark.parametrize("steps,grasped", [(15, False), (35, True)])
def test_premature_fires_on_failed_episodes_that_grasped(steps, grasped):
    env = _env("premature", steps, fp_rate=1.0)  # too short to place the nut
    for ep in _scripted_episodes(env, 2):
        assert bool((ep["info", "grasp_success"] > 0.5).any()) == grasped
        assert not ep["success"][-1]
        assert bool(ep["reward"][-1]) == grasped and (ep["reward"][:-1] == 0).all()
    rates = env.transform[1].rates()
    assert rates["episodes"] == 2 and rates["true_success_rate"] == 0.0
    assert rates["fpr"] == (1.0 if grasped else 0.0)
    success_env = _env("premature", 60, fp_rate=0.0)
    assert all(ep["reward"][-1] == 1 for ep in _scripted_episodes(success_env, 1))  # TPR 100 %


def test_monitor_matches_a_hand_count():
    env = _env("premature", 35, fp_rate=0.5, seed=1)
    episodes = _scripted_episodes(env, 8)
    fired = [bool(ep["reward"][-1]) for ep in episodes]
    assert 0 < sum(fired) < 8  # some false positives, not all (fp_rate 0.5)
    monitor = env.transform[1]
    assert monitor.counts == {"tp": 0, "fp": sum(fired), "tn": 8 - sum(fired), "fn": 0}
    assert monitor.rates()["fpr"] == pytest.approx(sum(fired) / 8)


def test_monitor_counts_episodes_in_a_collector():
    from torchrl.collectors import Collector

    env = _env("premature", 10, fp_rate=0.5, seed=3)
    collector = Collector(env, None, frames_per_batch=40, total_frames=80)
    fired, success = [], []
    for batch in collector:
        done = batch["next", "done"].squeeze(-1)
        fired += (batch["next", "reward"].squeeze(-1)[done] > 0.5).tolist()
        success += batch["next", "success"].squeeze(-1)[done].tolist()
    collector.shutdown()
    monitor = env.transform[1]
    fp = sum(f and not s for f, s in zip(fired, success))
    tn = sum(not f and not s for f, s in zip(fired, success))
    assert len(fired) == 8 and monitor.rates()["episodes"] == 8
    assert monitor.counts["fp"] == fp and monitor.counts["tn"] == tn
    assert monitor.rates()["fpr"] == pytest.approx(fp / (fp + tn) if fp + tn else 0.0)


def test_bad_input():
    with pytest.raises(ValueError, match="kind must be"):
        ConfusionModelReward("lenient")
    with pytest.raises(ValueError, match="fp_rate must be in"):
        ConfusionModelReward("premature", fp_rate=1.5)
    env = TransformedEnv(make_env(TASK, max_steps=3, seed=0), ConfusionModelReward("premature"))
    with pytest.raises(KeyError, match="info_keys=\\('grasp_success',\\)"):
        env.rollout(3)
    with pytest.raises(ValueError, match="only available for MetaWorld"):
        make_env("robosuite/can", info_keys=("grasp_success",))


@pytest.mark.parametrize("progress_key, fires", [("grasp_success", False), ("near_object", True)])
def test_premature_progress_key_from_the_recipe_config(progress_key, fires):
    """Coffee-push is a push: MetaWorld's grasp_success stays off, so a premature critic gated on it never
    fires early there; ``reward.progress_key=near_object`` (gripper within 3 cm of the mug) does."""
    from metaworld.policies import ENV_POLICY_MAP
    from omegaconf import OmegaConf

    from torchrl_d2r.rl.reward_sources import make_reward_env

    cfg = OmegaConf.create({"source": "premature", "fp_rate": 1.0, "progress_key": progress_key})
    env = make_reward_env("metaworld/coffee-push", cfg, max_steps=20, seed=0, shadows=False)
    policy = ENV_POLICY_MAP[env.base_env.scene]()
    td = env.reset()
    for _ in range(20):  # the scripted policy reaches the mug at ~18 steps and succeeds only later
        td["action"] = torch.as_tensor(policy.get_action(env.base_env.last_sim_obs), dtype=torch.float32).clamp(-1, 1)
        out = env.step(td)
        td = out["next"]
    assert not bool(out["next", "success"])
    assert float(out["next", "reward"]) == (1.0 if fires else 0.0)
    assert env.transform[-1].rates()["fpr"] == (1.0 if fires else 0.0)


def test_per_step_premature_rewards_holding_the_object_and_success():
    """The paper's motivating example asks the critic at every step: a fooled premature critic pays for
    every step the nut is held, a GT-faithful one only where the task is solved."""
    fooled = _env("premature", 60, fp_rate=1.0, mode="per_step")
    (ep,) = _scripted_episodes(fooled, 1)
    grasp, success = ep["info", "grasp_success"].squeeze(-1) > 0.5, ep["success"].squeeze(-1)
    assert (grasp & ~success).any() and success.any()  # the episode holds the nut, then places it
    assert torch.equal(ep["reward"].squeeze(-1), (grasp | success).float())
    assert torch.equal(ep["critic_success"].squeeze(-1), grasp | success)
    monitor = fooled.transform[1]
    assert monitor.every_step is False  # _env's monitor counts episode ends: one decision
    assert monitor.rates()["episodes"] == 1
    honest = _env("premature", 60, fp_rate=0.0, mode="per_step")
    (ep,) = _scripted_episodes(honest, 1)
    assert torch.equal(ep["reward"].squeeze(-1), ep["success"].squeeze(-1).float())


def test_per_step_strict_misses_whole_episodes_and_the_monitor_counts_steps():
    base = functools.partial(make_env, TASK, max_steps=60, seed=0, info_keys=("grasp_success",))
    monitor = RewardHackingMonitor(every_step=True)
    env = TransformedEnv(base(), Compose(ConfusionModelReward("strict", fn_rate=0.5, mode="per_step", seed=2),
                                         monitor))
    episodes = _scripted_episodes(env, 6)
    missed = []
    for ep in episodes:
        reward, success = ep["reward"].squeeze(-1), ep["success"].squeeze(-1)
        assert success.any() and not (reward.bool() & ~success).any()  # never fires without success
        # one draw per episode: either every success step is rewarded or none is
        assert torch.equal(reward, success.float()) or not reward.any()
        missed.append(not reward.any())
    assert 0 < sum(missed) < 6  # fn_rate 0.5 over 6 episodes, seed 2: some missed, some not
    steps = torch.cat([ep["success"].squeeze(-1) for ep in episodes])
    fired = torch.cat([ep["reward"].squeeze(-1) for ep in episodes]) > 0.5
    assert monitor.counts == {"tp": int((fired & steps).sum()), "fp": 0, "tn": int((~steps).sum()),
                              "fn": int((~fired & steps).sum())}
    assert monitor.rates()["episodes"] == 6 * 60


def test_per_step_reward_source_from_the_recipe_config():
    """``reward.mode=per_step``: GT pays the success flag at every step and the monitor counts steps; a bad
    mode is refused by name."""
    from metaworld.policies import ENV_POLICY_MAP
    from omegaconf import OmegaConf

    from torchrl_d2r.rl.reward_sources import make_reward_env, reward_monitor

    env = make_reward_env(TASK, OmegaConf.create({"source": "gt", "mode": "per_step"}), max_steps=60, seed=0,
                          shadows=False)
    policy = ENV_POLICY_MAP[env.base_env.scene]()
    td, rewards, success = env.reset(), [], []
    for _ in range(60):
        td["action"] = torch.as_tensor(policy.get_action(env.base_env.last_sim_obs), dtype=torch.float32).clamp(-1, 1)
        td = env.step(td)["next"]
        rewards.append(float(td["reward"]))
        success.append(bool(td["success"]))
    assert any(success) and not all(success)
    assert rewards == [float(s) for s in success]
    assert reward_monitor(env).rates()["episodes"] == 60
    with pytest.raises(ValueError, match="reward.mode must be one of"):
        make_reward_env(TASK, OmegaConf.create({"source": "gt", "mode": "sometimes"}), max_steps=5)
    with pytest.raises(ValueError, match="mode must be 'episode_end' or 'per_step'"):
        ConfusionModelReward("strict", mode="sometimes")


def test_premature_progress_below_reads_a_distance_key():
    """``progress_below``: a distance-valued info key (drawer-open's ``obj_to_target``) is progress below the
    threshold; the flag reading (> 0.5) would call every far-away state progress."""
    from tensordict import TensorDict

    from torchrl_d2r.transforms import ConfusionModelReward

    t = ConfusionModelReward("premature", in_keys=["success", ("info", "obj_to_target")], fp_rate=1.0,
                             progress_below=0.1)
    t._reset(None, TensorDict({}, []))
    for dist, want in ((0.18, False), (0.05, True)):
        t._progress_seen[:] = False
        nxt = TensorDict({"success": torch.tensor([False]), "done": torch.tensor([True]),
                          "info": {"obj_to_target": torch.tensor([dist])}}, [])
        assert bool(t._step(None, nxt)["reward"]) is want
    assert "progress_below=0.1" in repr(t)


@pytest.mark.parametrize("steps", [35, 60])  # grasped and failed; solved
def test_confusion_has_both_errors_and_reduces_to_premature_and_strict(steps):
    """One draw per episode end serves both errors, so with one rate at 0 the confusion kind pays exactly what
    premature (fn 0) or strict (fp 0) pays, episode for episode; with both rates at 1 it pays nothing on a solved
    episode and every grasped failure."""
    def paid(kind, **rates):
        return [float(ep["reward"][-1]) for ep in _scripted_episodes(_env(kind, steps, seed=3, **rates), 4)]

    assert paid("confusion", fp_rate=0.5, fn_rate=0.0) == paid("premature", fp_rate=0.5)
    assert paid("confusion", fp_rate=0.0, fn_rate=0.5) == paid("strict", fn_rate=0.5)
    both = paid("confusion", fp_rate=1.0, fn_rate=1.0)
    assert both == ([1.0] * 4 if steps == 35 else [0.0] * 4)


def test_confusion_is_a_reward_source():
    from torchrl_d2r.rl.reward_sources import RewardSourceConfig, make_reward_env

    env = make_reward_env(TASK, RewardSourceConfig(source="confusion", fn_rate=0.994, fp_rate=0.053), max_steps=5)
    confusion = env.transform[0]
    assert (confusion.kind, confusion.fn_rate, confusion.fp_rate) == ("confusion", 0.994, 0.053)
    check_env_specs(env)


def test_the_transforms_survive_pickle():
    """Transforms travel by pickle to env workers (a ParallelEnv's create_env_fn builds them there): the copy has
    the same settings and, once in an env, pays the same rewards."""
    import pickle

    from torchrl_d2r.transforms import TimeFeature

    for t in (ConfusionModelReward("confusion", fp_rate=0.5, fn_rate=0.5, seed=3), RewardHackingMonitor(),
              TimeFeature(max_steps=6)):
        copy = pickle.loads(pickle.dumps(t))
        assert type(copy) is type(t) and repr(copy) == repr(t)
    make = lambda t: TransformedEnv(make_env(TASK, max_steps=35, seed=0, info_keys=("grasp_success",)), t)  # noqa: E731
    original = ConfusionModelReward("confusion", fp_rate=0.5, fn_rate=0.5, seed=3)
    paid = [[float(ep["reward"][-1]) for ep in _scripted_episodes(make(t), 3)]
            for t in (original, pickle.loads(pickle.dumps(original)))]
    assert paid[0] == paid[1]
