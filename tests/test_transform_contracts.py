"""TorchRL's transform contracts for the reward transforms and the time feature, the way TorchRL tests its own
(``test/transforms/_transforms_common.py::TransformBase``): single / serial / parallel envs, transforms inside and
outside batched envs, ``clone``, ``state_dict``, replay buffers, seeding and ``repr``. On
:class:`~torchrl_d2r.testing.EpisodeEnv`, a tiny seeded env with the keys the transforms read, and the brightness VLM
double (no model is loaded)."""
from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorDictReplayBuffer
from torchrl.envs import Compose, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.testing import EpisodeEnv, LastFrameBrightnessBackend, make_episode_env
from torchrl_d2r.transforms import (ConfusionModelReward, RewardHackingMonitor, SeedingTransformedEnv, TimeFeature,
                                    VLMRewardTransform)

T = 4


def _vlm(**kwargs):
    critic = VLMSuccessDetector(LastFrameBrightnessBackend(), instruction="push the mug", image_size=8)
    return VLMRewardTransform(critic, **kwargs)


# module-level factories: spawned ParallelEnv workers rebuild the transforms from them
FACTORIES = {
    "confusion": functools.partial(ConfusionModelReward, "premature", fp_rate=0.5, seed=7),
    "monitor": RewardHackingMonitor,
    "vlm": _vlm,
    "time_feature": functools.partial(TimeFeature, T),
}


def all_transforms():
    """Every transform at once (the VLM reward under its own key), as the recipes chain them."""
    return Compose(TimeFeature(T), _vlm(out_keys=["vlm_reward"]),
                   ConfusionModelReward("premature", fp_rate=0.5, seed=7), RewardHackingMonitor())


def _env(name, seed=0):
    return TransformedEnv(EpisodeEnv(T, seed), FACTORIES[name]())


# ---- the env forms -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(FACTORIES))
def test_single_env_check(name):
    env = _env(name)
    check_env_specs(env)
    env.rollout(3 * T, break_when_any_done=False)


@pytest.mark.parametrize("name", list(FACTORIES))
def test_serial_env_check(name):
    env = TransformedEnv(SerialEnv(2, [functools.partial(EpisodeEnv, T, s) for s in range(2)]), FACTORIES[name]())
    check_env_specs(env)
    env.close()


@pytest.mark.parametrize("name", list(FACTORIES))
def test_trans_serial_env_check(name):
    env = SerialEnv(2, [functools.partial(make_episode_env, T, s, FACTORIES[name]) for s in range(2)])
    check_env_specs(env)
    env.close()


def test_parallel_env_check():
    env = TransformedEnv(ParallelEnv(2, [functools.partial(EpisodeEnv, T, s) for s in range(2)],
                                     mp_start_method="spawn"), all_transforms())
    check_env_specs(env)
    td = env.rollout(2 * T, break_when_any_done=False)
    assert td["observation"].shape[-1] == 4  # the time feature
    assert env.transform[-1].rates()["episodes"] == 4
    env.close()


@pytest.mark.slow
def test_trans_parallel_env_check():
    env = ParallelEnv(2, [functools.partial(make_episode_env, T, s, all_transforms) for s in range(2)],
                      mp_start_method="spawn")
    check_env_specs(env)
    td = env.rollout(2 * T, break_when_any_done=False)
    assert td["next", "vlm_scored"].squeeze(-1).nonzero()[:, 1].tolist() == [T - 1, 2 * T - 1] * 2
    env.close()


# ---- clones are independent, state is checkpointable -------------------------------------------

def _state(t):
    if isinstance(t, ConfusionModelReward):
        return t._generator.get_state().clone(), t._progress_seen.clone(), t._episode_u.clone()
    if isinstance(t, RewardHackingMonitor):
        return dict(t.counts), t.malformed
    if isinstance(t, VLMRewardTransform):
        return [len(f) for f in t._episode_frames], {k: v for k, v in t.counters.items() if k != "seconds"}
    return ()


def _same(a, b):
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


@pytest.mark.parametrize("name", list(FACTORIES))
def test_clone_is_independent_of_the_original(name):
    env = _env(name)
    env.rollout(T + 2, break_when_any_done=False)  # mid-episode: frames, counts, draws all non-trivial
    original = env.transform
    before = _state(original)
    copy = original.clone()
    assert copy is not original and _same(_state(copy), before)
    other = TransformedEnv(EpisodeEnv(T, 1), copy)
    other.rollout(3 * T, break_when_any_done=False)
    assert _same(_state(original), before), "stepping the clone changed the original"
    if name == "monitor":
        assert copy.counts != original.counts and sum(copy.counts.values()) == 1 + 3


@pytest.mark.parametrize("name", list(FACTORIES))
def test_state_dict_resumes_the_episode(name):
    """A checkpoint taken mid-episode, loaded into a fresh transform, gives the same outputs from there on."""
    env = _env(name)
    td = env.rollout(T + 2, break_when_any_done=False)
    state = env.transform.state_dict()
    sim = env.base_env
    fresh = TransformedEnv(EpisodeEnv(T, 0), FACTORIES[name]())
    fresh.transform.load_state_dict(state)
    fresh.base_env.__dict__.update({k: sim.__dict__[k] for k in ("_t", "_grasp", "_succeed")})
    fresh.base_env._rng = np.random.default_rng()
    fresh.base_env._rng.bit_generator.state = sim._rng.bit_generator.state
    nxt = td[-1]["next"].exclude("reward", "done", "terminated", "truncated")
    def policy(td):
        return td.set("action", torch.zeros(2))

    a = env.rollout(2 * T, policy, auto_reset=False, tensordict=nxt.clone(), break_when_any_done=False)
    b = fresh.rollout(2 * T, policy, auto_reset=False, tensordict=nxt.clone(), break_when_any_done=False)
    assert (a.contiguous() == b.contiguous()).all()
    assert _same(_state(env.transform), _state(fresh.transform))


def test_state_dict_holds_the_state_in_an_env_checkpoint(tmp_path):
    env = TransformedEnv(EpisodeEnv(T, 0), all_transforms())
    env.rollout(3 * T, break_when_any_done=False)
    torch.save(env.state_dict(), tmp_path / "env.pt")
    fresh = TransformedEnv(EpisodeEnv(T, 0), all_transforms())
    fresh.load_state_dict(torch.load(tmp_path / "env.pt", weights_only=False))
    assert fresh.transform[-1].counts == env.transform[-1].counts
    assert fresh.transform[1].counters == env.transform[1].counters
    assert torch.equal(fresh.transform[2]._generator.get_state(), env.transform[2]._generator.get_state())
    with pytest.raises(KeyError, match="unknown state"):
        RewardHackingMonitor().set_extra_state({"bogus": 1})


# ---- replay buffers --------------------------------------------------------------------------

def _stored_transitions():
    env = TransformedEnv(EpisodeEnv(T, 0), all_transforms())
    return env.rollout(2 * T, break_when_any_done=False).exclude("observation", ("next", "observation")).set(
        "observation", torch.zeros(2 * T, 3)).set(("next", "observation"), torch.zeros(2 * T, 3))


@pytest.mark.parametrize("rb_type", [ReplayBuffer, TensorDictReplayBuffer])
@pytest.mark.parametrize("name", ["confusion", "monitor"])
def test_env_only_transforms_refuse_replay_buffer_data(rb_type, name):
    rb = rb_type(storage=LazyTensorStorage(16), batch_size=4)
    rb.append_transform(FACTORIES[name]())
    rb.extend(_stored_transitions())
    with pytest.raises(NotImplementedError, match="works inside an env only"):
        rb.sample()
    with pytest.raises(NotImplementedError, match="replay-buffer samples"):
        FACTORIES[name]()(_stored_transitions())


@pytest.mark.parametrize("rb_type", [ReplayBuffer, TensorDictReplayBuffer])
def test_time_feature_on_replay_buffer_samples(rb_type):
    rb = rb_type(storage=LazyTensorStorage(16), batch_size=5)
    rb.append_transform(TimeFeature(T))
    data = _stored_transitions()
    rb.extend(data)
    sample = rb.sample()
    step, nstep = sample["step_count"].float(), sample["next", "step_count"].float()
    assert torch.allclose(sample["observation"][:, -1:], step / T)
    assert torch.allclose(sample["next", "observation"][:, -1:], nstep / T)


@pytest.mark.parametrize("rb_type", [ReplayBuffer, TensorDictReplayBuffer])
def test_vlm_reward_relabels_replay_buffer_episodes(rb_type):
    env = TransformedEnv(EpisodeEnv(T, 0), _vlm())
    data = env.rollout(2 * T, break_when_any_done=False)
    rb = rb_type(storage=LazyTensorStorage(4), batch_size=2)
    rb.append_transform(_vlm())
    rb.extend(data.exclude(("next", "reward")).unsqueeze(0).expand(2, 2 * T).clone())
    sample = rb.sample()
    assert torch.equal(sample["next", "reward"][0], data["next", "reward"])


# ---- seeding ---------------------------------------------------------------------------------

# ConfusionModelReward(kind, mode, seed=7) on EpisodeEnv(4, seed=0), 40 steps, as recorded before clones,
# state_dict and set_seed were added (commit aed4f3f): the same seed must keep giving the same decisions.
REFERENCE = {
    ("premature", "episode_end"): "0001000100000000000100000000000000000001",
    ("strict", "episode_end"): "0001000100000000000000000000000000000000",
    ("premature", "per_step"): "0011011100000000011101110000000001110000",
    ("strict", "per_step"): "0011000000000000000000000000000000000000",
}


def _decisions(env, steps=40):
    td = env.rollout(steps, break_when_any_done=False)
    return "".join(str(int(d)) for d in td["next", "critic_success"].reshape(-1).tolist())


@pytest.mark.parametrize("kind,mode", list(REFERENCE))
def test_same_seed_same_decisions_as_before(kind, mode):
    rate = {"fp_rate": 0.5} if kind == "premature" else {"fn_rate": 0.5}
    make = functools.partial(ConfusionModelReward, kind, mode=mode, seed=7, **rate)
    assert _decisions(TransformedEnv(EpisodeEnv(T, 0), make())) == REFERENCE[kind, mode]
    # set_seed(7) on a transform built with another seed draws what seed=7 draws
    env = SeedingTransformedEnv(EpisodeEnv(T, 123), make(seed=99))
    env.set_seed(0)  # the base env gets seed 0, the critic 0 too
    reseeded = _decisions(env)
    env = SeedingTransformedEnv(EpisodeEnv(T, 123), make(seed=99))
    env.base_env.set_seed(0)
    env.transform.set_seed(0)
    assert _decisions(env) == reseeded
    env = SeedingTransformedEnv(EpisodeEnv(T, 0), make(seed=99))
    env.transform.set_seed(7)
    assert _decisions(env) == REFERENCE[kind, mode]


def test_set_seed_reaches_the_critic_inside_a_compose_and_nested_envs():
    critic = ConfusionModelReward("premature", seed=0)
    inner = SeedingTransformedEnv(EpisodeEnv(T, 0), Compose(critic, RewardHackingMonitor()))
    outer = TransformedEnv(inner, TimeFeature(T))  # TorchRL's set_seed seeds the base env: the inner one here
    outer.set_seed(41)
    assert critic.seed == 41
    plain = TransformedEnv(EpisodeEnv(T, 0), ConfusionModelReward("premature", seed=0))
    plain.set_seed(41)
    assert plain.transform.seed == 0  # TorchRL's own TransformedEnv does not seed its transforms


def _worker(seed):
    env = EpisodeEnv(T, seed=0, p_grasp=1.0, p_success=0.0)  # every episode grasps and fails: each draw shows
    return SeedingTransformedEnv(env, ConfusionModelReward("premature", fp_rate=0.5, seed=0))


@pytest.mark.slow
def test_parallel_workers_seeded_with_set_seed_draw_differently():
    env = ParallelEnv(2, [functools.partial(_worker, s) for s in range(2)], mp_start_method="spawn")
    td = env.rollout(20 * T, break_when_any_done=False)  # every worker built with seed=0: the same draws
    fired = td["next", "critic_success"].squeeze(-1)
    assert torch.equal(fired[0], fired[1])
    env.set_seed(5)  # ParallelEnv gives each worker its own seed
    td = env.rollout(20 * T, break_when_any_done=False)
    fired = td["next", "critic_success"].squeeze(-1)
    assert not torch.equal(fired[0], fired[1])
    env.close()


# ---- repr for every reward model ---------------------------------------------------------------

def test_repr_for_every_reward_model(tiny_vlm):
    from torchrl_d2r.critics.registry import REWARD_MODELS, make_reward_model
    from torchrl_d2r.critics.roboclip import RoboCLIPRewardModel
    from torchrl_d2r.critics.s3d import S3D

    demo = np.random.default_rng(0).integers(0, 255, (12, 16, 16, 3), dtype=np.uint8)
    for name in REWARD_MODELS:
        if name == "roboclip":  # random S3D weights, a text target (no files)
            torch.manual_seed(0)
            model = RoboCLIPRewardModel(S3D(np.array(["close", "the", "box"])), target_text="close the box",
                                        num_frames=8, size=32)
        else:  # TOPReward reads log-likelihoods in process: the tiny Qwen3-VL
            backend = tiny_vlm if name == "topreward" else LastFrameBrightnessBackend()
            model = make_reward_model(name, backend, instruction="push the mug", demo=demo)
        text = repr(VLMRewardTransform(model))
        assert text.startswith(f"VLMRewardTransform(critic={type(model).__name__}"), text
        backend = getattr(model, "backend", None)
        assert ("backend=" in text) == (backend is not None), text
        assert backend is None or f"backend={backend.name!r}" in text
    for t in (ConfusionModelReward("strict", seed=3), RewardHackingMonitor(), TimeFeature(T)):
        assert repr(t).startswith(type(t).__name__ + "(")
    assert "seed=3" in repr(ConfusionModelReward("strict", seed=3))
