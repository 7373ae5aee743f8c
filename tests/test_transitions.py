"""torchrl's MultiStepTransform against the hand-rolled n-step transitions of ``to_training_data`` (issue 18 §1):
the same targets where both emit a transition, but different end flags and a held-back tail — the reason
``to_training_data`` keeps its own (see its docstring)."""
from __future__ import annotations

import pytest
import torch
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs.transforms import MultiStepTransform

from test_training_data import _episodes
from torchrl_d2r.rl.transitions import to_training_data, transition_keys

N, GAMMA = 3, 0.9


def _both(lengths):
    episodes = _episodes(lengths)
    ours = to_training_data(episodes, transition_keys(False, n_steps=N), n_steps=N, gamma=GAMMA)
    flat = episodes.clone()
    flat["next", "terminated"] = flat["next", "done"].clone()  # the same terminal-at-end input
    rb = ReplayBuffer(storage=LazyTensorStorage(100), transform=MultiStepTransform(N, GAMMA))
    rb.extend(flat)
    return ours, rb[:]


@pytest.mark.parametrize("lengths", [[5, 4], [6], [3, 7, 4]])
def test_multistep_transform_gives_the_same_targets_where_it_emits(lengths):
    ours, theirs = _both(lengths)
    n = len(theirs)
    torch.testing.assert_close(theirs["next", "reward"], ours["next", "reward"][:n])
    torch.testing.assert_close(theirs["next", "observation"], ours["next", "observation"][:n])
    assert theirs["steps_to_next_obs"].reshape(-1).tolist() == ours["steps_to_next_obs"][:n].reshape(-1).tolist()


@pytest.mark.parametrize("lengths", [[5, 4], [6], [3, 7, 4]])
def test_multistep_transform_differs_in_end_flags_and_holds_back_a_tail(lengths):
    ours, theirs = _both(lengths)
    # (2) an extend-time transform: the last n_steps transitions wait for the next extend
    assert len(ours) == sum(lengths) and len(theirs) == sum(lengths) - N
    # (1) its windows that reach an episode's last step keep their first step's flags: not terminal, so a TD
    # target would bootstrap from the terminal observation; ours are terminal there
    n = len(theirs)
    ends = (ours["steps_to_next_obs"][:n].reshape(-1) < N) | ours["next", "done"][:n].reshape(-1)
    ours_term, theirs_term = ours["next", "terminated"][:n].reshape(-1), theirs["next", "terminated"].reshape(-1)
    assert ours_term[ends].all()
    differing = (ours_term != theirs_term).nonzero().reshape(-1).tolist()
    reach_end = (ends & ~theirs["next", "done"].reshape(-1)).nonzero().reshape(-1).tolist()
    assert differing == reach_end
    # every episode before the held-back tail has its n - 1 such windows (each of these lengths is >= n)
    assert len(differing) == (N - 1) * (len(lengths) - 1)
