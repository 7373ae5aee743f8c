"""TimeFeature: the time fraction appended to the state, in an env, a batched env and on replay data."""
from __future__ import annotations

import pytest
import torch
from torchrl.envs import SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_d2r.envs import make_env
from torchrl_d2r.transforms import TimeFeature


def _env(steps=6):
    return TransformedEnv(make_env("metaworld/drawer-open", max_steps=steps), TimeFeature(steps))


def test_time_feature_in_an_env_and_a_batched_env():
    env = _env()
    check_env_specs(env)
    td = env.rollout(6)
    assert td["observation"].shape == (6, 40)
    assert torch.allclose(td["observation"][:, -1], torch.arange(6) / 6)
    assert torch.allclose(td["next", "observation"][:, -1], torch.arange(1, 7) / 6)
    # the state itself is untouched
    base = make_env("metaworld/drawer-open", max_steps=6).rollout(1)
    assert torch.allclose(env.reset()["observation"][:39], base["observation"][0], atol=0.05)
    batched = SerialEnv(2, _env)
    check_env_specs(batched)
    assert batched.rollout(3)["next", "observation"].shape == (2, 3, 40)


def test_time_feature_on_replay_data_matches_the_env():
    env = make_env("metaworld/drawer-open", max_steps=5)
    td = env.rollout(5)
    env_td = TransformedEnv(make_env("metaworld/drawer-open", max_steps=5), TimeFeature(5)).rollout(5)
    out = TimeFeature(5)(td.clone())
    assert torch.allclose(out["observation"][:, -1], env_td["observation"][:, -1])
    assert torch.allclose(out["next", "observation"][:, -1], env_td["next", "observation"][:, -1])


def test_time_feature_errors_name_the_fix():
    with pytest.raises(ValueError, match="max_steps"):
        TimeFeature(0)
    td = make_env("metaworld/drawer-open", max_steps=3).rollout(2).exclude("step_count")
    with pytest.raises(KeyError, match="StepCounter"):
        TimeFeature(3)(td)


def test_recipe_demos_get_the_time_feature(demo_dataset):
    from torchrl_d2r.rl.transitions import demo_transitions, transition_keys

    keys = transition_keys(False, n_steps=3)
    plain = demo_transitions(demo_dataset, keys, pixels=False, n_steps=3)
    timed = demo_transitions(demo_dataset, keys, pixels=False, n_steps=3, time_feature_steps=100)
    assert timed["observation"].shape[-1] == plain["observation"].shape[-1] + 1
    assert torch.equal(timed["observation"][:, :-1], plain["observation"])
    assert timed["observation"][0, -1] == 0 and timed["next", "observation"][0, -1] == pytest.approx(0.03)
