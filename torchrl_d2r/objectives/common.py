"""What IBRL's and RLPD's losses share: the accepted keys, the Q-ensemble call, value estimators, reduction."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite
from torchrl.objectives import LossModule, ValueEstimators
from torchrl.objectives.utils import default_value_kwargs

__all__ = ["EnsembleCriticLoss", "action_bounds"]


def action_bounds(action_spec, bounds) -> tuple[torch.Tensor, torch.Tensor]:
    """Low and high action bounds from a ``Bounded`` spec (or a Composite holding ``"action"``) or a pair."""
    if (action_spec is None) == (bounds is None):
        raise ValueError("One of 'bounds' and 'action_spec' must be provided, but not both or none. "
                         f"Got bounds={bounds} and action_spec={action_spec}.")
    if action_spec is not None:
        if isinstance(action_spec, Composite):
            action_spec = action_spec["action"]
        if not isinstance(action_spec, Bounded):
            raise ValueError(f"action_spec is not of type Bounded but {type(action_spec)}.")
        return action_spec.space.low.clone(), action_spec.space.high.clone()
    low, high = (torch.as_tensor(b, dtype=torch.float32) for b in bounds)
    return low, high


class EnsembleCriticLoss(LossModule):
    """Base of the actor / Q-ensemble losses: ``qvalue_network`` writes ``state_action_value`` ``[..., H]``."""

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys, configurable with ``set_keys(name=key)``.

        Attributes:
            action: the action. Defaults to ``"action"``.
            state_action_value: the critic's output. Defaults to ``"state_action_value"``.
            priority: where the TD error is written. Defaults to ``"td_error"``.
            reward: the reward. Defaults to ``"reward"``.
            done: episode end. Defaults to ``"done"``.
            terminated: true termination (no bootstrap). Defaults to ``"terminated"``.
            priority_weight: importance weights. Defaults to ``"priority_weight"``.
        """

        action: NestedKey = "action"
        state_action_value: NestedKey = "state_action_value"
        priority: NestedKey = "td_error"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0

    # ---- keys -----------------------------------------------------------------------------------
    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(value=self.tensor_keys.state_action_value, reward=self.tensor_keys.reward,
                                           done=self.tensor_keys.done, terminated=self.tensor_keys.terminated)
        self._in_keys = None

    @property
    def in_keys(self):
        if self._in_keys is None:
            keys = [self.tensor_keys.action, ("next", self.tensor_keys.reward), ("next", self.tensor_keys.done),
                    ("next", self.tensor_keys.terminated), *self.actor_network.in_keys,
                    *[("next", k) for k in self.actor_network.in_keys], *self.qvalue_network.in_keys]
            self._in_keys = list(dict.fromkeys(keys))
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values):
        self._in_keys = values

    def _q(self, td: TensorDictBase, action: torch.Tensor, params) -> torch.Tensor:
        td = td.select(*self.qvalue_network.in_keys, strict=False).set(self.tensor_keys.action, action)
        with params.to_module(self.qvalue_network):
            return self.qvalue_network(td)[self.tensor_keys.state_action_value]  # [..., H]

    def _reduce_loss(self, loss: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
        weights = tensordict.get(self.tensor_keys.priority_weight, None)
        if weights is not None:
            loss = loss * weights.reshape(loss.shape)
        if self.reduction == "mean":
            return loss.mean()
        if self.reduction == "sum":
            return loss.sum()
        return loss

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """TD0 by default; TD1/TD(λ) for n-step-like targets. ``gamma`` goes here, not in the constructor."""
        from torchrl.objectives.value import TD0Estimator, TD1Estimator, TDLambdaEstimator

        value_type = value_type or self.default_value_estimator
        self.value_type = value_type
        hp = dict(default_value_kwargs(value_type))
        hp.update(hyperparams)
        classes = {ValueEstimators.TD0: TD0Estimator, ValueEstimators.TD1: TD1Estimator,
                   ValueEstimators.TDLambda: TDLambdaEstimator}
        if value_type not in classes:
            raise NotImplementedError(f"{type(self).__name__} supports {list(classes)}, got {value_type}.")
        self._value_estimator = classes[value_type](value_network=None, **hp)
        self._value_estimator.set_keys(value=self.tensor_keys.state_action_value, reward=self.tensor_keys.reward,
                                       done=self.tensor_keys.done, terminated=self.tensor_keys.terminated)
        return self
