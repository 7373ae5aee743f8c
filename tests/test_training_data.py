"""Transitions for the learners: terminal-at-end and n-step returns over whole episodes."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_d2r.rl.transitions import to_training_data, transition_keys


def _episodes(lengths, reward_at_end=1.0):
    """Flat episodes end to end: observation = global step index, reward only at each episode's last step."""
    obs, nxt, rew, done = [], [], [], []
    t0 = 0
    for n in lengths:
        for t in range(n):
            obs.append(t0 + t)
            nxt.append(t0 + t + 1)
            rew.append(reward_at_end if t == n - 1 else 0.0)
            done.append(t == n - 1)
        t0 += n + 1
    n = len(obs)
    f = lambda x: torch.tensor(x, dtype=torch.float32).unsqueeze(-1)  # noqa: E731
    d = torch.tensor(done).unsqueeze(-1)
    return TensorDict({"observation": f(obs), "action": torch.zeros(n, 1),
                       "next": {"observation": f(nxt), "reward": f(rew), "done": d,
                                "terminated": torch.zeros_like(d), "truncated": d.clone()}}, [n])


def test_terminal_at_end_marks_the_last_step_terminal():
    out = to_training_data(_episodes([4, 3]), transition_keys(False))
    assert out["next", "terminated"].squeeze(-1).tolist() == [False] * 3 + [True] + [False] * 2 + [True]
    assert "steps_to_next_obs" not in out.keys()


def test_n_step_returns_per_episode():
    gamma = 0.9
    out = to_training_data(_episodes([5, 4]), transition_keys(False, n_steps=3), n_steps=3, gamma=gamma)
    assert out.shape == (9,)
    # episode 1, steps 0..4: the end reward r=1 at step 4 reaches step 2 as gamma^2, step 3 as gamma, step 4 as 1
    torch.testing.assert_close(out["next", "reward"][:5].squeeze(-1), torch.tensor([0, 0, gamma ** 2, gamma, 1.0]))
    assert out["steps_to_next_obs"][:5].squeeze(-1).tolist() == [3, 3, 3, 2, 1]
    # next observation is 3 steps ahead, clipped at the episode's end
    assert out["next", "observation"][:5].squeeze(-1).tolist() == [3, 4, 5, 5, 5]
    # windows that reach the end are terminal; the others bootstrap
    assert out["next", "terminated"][:5].squeeze(-1).tolist() == [False, False, True, True, True]
    # episode 2 (observations 6..9) never sees episode 1's reward
    torch.testing.assert_close(out["next", "reward"][5:].squeeze(-1), torch.tensor([0, gamma ** 2, gamma, 1.0]))
    assert out["next", "observation"][5:].squeeze(-1).tolist() == [9, 10, 10, 10]


def test_n_step_bootstrap_discount_is_gamma_to_the_n():
    from torchrl.objectives.value import TD0Estimator
    from tensordict.nn import TensorDictModule

    gamma = 0.9
    out = to_training_data(_episodes([6]), transition_keys(False, n_steps=3), n_steps=3, gamma=gamma)
    value = TensorDictModule(lambda o: torch.ones_like(o), in_keys=["observation"], out_keys=["state_value"])
    est = TD0Estimator(gamma=gamma, value_network=value)
    target = est.value_estimate(_with_next_value(out)).squeeze(-1)
    # step 0: no reward within 3 steps, bootstrap V(s3)=1 discounted by gamma^3
    assert target[0].item() == pytest.approx(gamma ** 3)
    assert target[-1].item() == pytest.approx(1.0)  # terminal: reward only


def _with_next_value(td):
    td = td.clone()
    td["next", "state_value"] = torch.ones_like(td["next", "reward"])
    return td


def test_n_step_rejects_a_cut_episode():
    td = _episodes([5])[:3]
    with pytest.raises(ValueError, match="whole episodes"):
        to_training_data(td, transition_keys(False, n_steps=3), n_steps=3)
