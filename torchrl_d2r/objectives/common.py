"""What IBRL's and RLPD's losses share: the accepted keys, the Q-ensemble call, value estimators, reduction."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictParams
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.objectives import LossModule, ValueEstimators
from torchrl.objectives.utils import _GAMMA_LMBDA_DEPREC_ERROR, default_value_kwargs

from torchrl_d2r.objectives.networks import EnsembleLinear, EnsembleQMLP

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


def _ensemble_head_params(network) -> tuple[list[tuple[str, ...]] | None, int | None]:
    """The parameter keys that hold one slice per Q head (the weights and biases of every
    :class:`~torchrl_d2r.objectives.networks.EnsembleLinear` of an ``EnsembleQMLP``), and the number of heads;
    ``(None, None)`` for any other Q-network, or one whose ensemble layers live outside an ``EnsembleQMLP``."""
    modules = dict(network.named_modules())
    owned = {f"{name}.{sub}" if name else sub for name, m in modules.items() if isinstance(m, EnsembleQMLP)
             for sub, child in m.named_modules() if isinstance(child, EnsembleLinear)}
    ensemble = [name for name, m in modules.items() if isinstance(m, EnsembleLinear)]
    if not ensemble or set(ensemble) != owned:
        return None, None
    heads = {modules[name].weight.shape[0] for name in ensemble}
    if len(heads) != 1:
        return None, None
    keys = [(*name.split("."), leaf) for name in ensemble for leaf in ("weight", "bias")]
    return keys, heads.pop()


class EnsembleCriticLoss(LossModule):
    """Base of the actor / Q-ensemble losses: ``qvalue_network`` writes ``state_action_value`` ``[..., H]``.

    It holds what the subclasses' constructors share (the ``gamma`` refusal, the functional actor and Q-network
    with their optional target parameters, the action bounds as ``min_action``/``max_action`` buffers, the
    loss function and the reduction), the accepted keys, the Q-ensemble call, the priority write and the
    value estimator.

    Args:
        actor_network: the actor.
        qvalue_network: the Q ensemble.

    Keyword Args:
        action_spec / bounds: the action bounds (one of the two).
        delay_actor, delay_qvalue: keep target parameters for the actor / the Q-network.
        loss_function: ``"l2"``, ``"l1"`` or ``"smooth_l1"``.
        gamma: refused (``TypeError``): pass it to :meth:`make_value_estimator`.
        reduction: ``"mean"``, ``"sum"`` or ``"none"``.
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys, configurable with ``set_keys(name=key)``.

        Attributes:
            action: the action. Defaults to ``"action"``.
            state_action_value: the Q-network's output. Defaults to ``"state_action_value"``.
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

    def __init__(
        self,
        actor_network: TensorDictModule,
        qvalue_network: TensorDictModule,
        *,
        action_spec: TensorSpec | None = None,
        bounds: tuple | None = None,
        delay_actor: bool = True,
        delay_qvalue: bool = True,
        loss_function: str = "l2",
        gamma: float | None = None,
        reduction: str = "mean",
    ) -> None:
        if gamma is not None:
            raise TypeError(_GAMMA_LMBDA_DEPREC_ERROR)
        super().__init__()
        self._in_keys = None
        self.convert_to_functional(actor_network, "actor_network", create_target_params=delay_actor)
        self.convert_to_functional(qvalue_network, "qvalue_network", create_target_params=delay_qvalue)
        low, high = action_bounds(action_spec, bounds)
        self.register_buffer("min_action", low)
        self.register_buffer("max_action", high)
        self.loss_function = loss_function
        self.reduction = reduction
        self._head_param_keys, self.num_qvalue_heads = _ensemble_head_params(self.qvalue_network)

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

    def qvalues(self, td: TensorDictBase, action: torch.Tensor, *, target: bool = False) -> torch.Tensor:
        """Every Q head's value of ``action`` in ``td``'s states, ``[..., H]``, with the trained (or, ``target``,
        the target) Q-network parameters: the public path for acting rules (IBRL's actor) and diagnostics."""
        params = getattr(self, "target_qvalue_network_params", None) if target else None
        return self._q(td, action, params if params is not None else self.qvalue_network_params)

    def _q(self, td: TensorDictBase, action: torch.Tensor, params) -> torch.Tensor:
        td = td.select(*self.qvalue_network.in_keys, strict=False).set(self.tensor_keys.action, action)
        # Detached parameters (a plain TensorDict: the actor loss's frozen Q-network, a target's sliced heads) go in
        # as plain tensors. tensordict's default (preserve_module_state) wraps each in a fresh Parameter that
        # requires grad, and the actor loss's backward then computes, and drops, a weight gradient for every
        # Q layer: a third of an IBRL update's matmuls at 3 x 512 (docs/benchmarks.md).
        frozen = not isinstance(params, TensorDictParams)
        with params.to_module(self.qvalue_network, preserve_module_state=not frozen):
            return self.qvalue_network(td)[self.tensor_keys.state_action_value]  # [..., H]

    def _q_heads(self, td: TensorDictBase, action: torch.Tensor, params, heads: torch.Tensor | None) -> torch.Tensor:
        """The values of the heads ``heads`` only (``[..., len(heads)]``; all heads when None). With an
        :class:`~torchrl_d2r.objectives.EnsembleQMLP` Q-network only those heads run: a target that takes the min
        over a random pair of 10 heads costs a fifth of the full ensemble's forward, with the same values (each
        head is its own slice of one batched matmul). Gradients do not flow through the sliced parameters: this
        is for targets, under ``no_grad``."""
        if heads is None:
            return self._q(td, action, params)
        if self._head_param_keys is None:  # another Q-network: run all heads, keep those asked for
            return self._q(td, action, params)[..., heads]
        sub = params.data.clone(recurse=False)
        for key in self._head_param_keys:
            sub.set(key, sub.get(key)[heads])
        return self._q(td, action, sub)

    def _write_priority(self, tensordict: TensorDictBase, td_error: torch.Tensor) -> None:
        """Writes the TD error (detached, the batch's shape: the max over heads of the squared error) into the
        input tensordict under ``tensor_keys.priority``, as TorchRL's ``TD3Loss`` and ``REDQLoss`` do, so a
        :class:`~torchrl.data.TensorDictPrioritizedReplayBuffer` can ``update_tensordict_priority`` from it."""
        tensordict.set(self.tensor_keys.priority, td_error.detach().reshape(tensordict.shape))

    def _reduce_loss(self, loss: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
        """TorchRL's reduction (``LossModule._reduce_loss``): with prioritized-replay weights (unless
        ``use_prioritized_weights=False``) the mean is Σ l·w / Σ w, the importance-weighted mean; masks in the
        input are honoured; without either it is ``loss.mean()``, as before."""
        weights = self._maybe_get_priority_weight(tensordict)
        if weights is not None:
            weights = weights.reshape(loss.shape)
        return super()._reduce_loss(loss, tensordict, weights=weights)

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """TD(0), the only estimator these losses take. ``gamma`` goes here, not in the constructor.

        n-step targets come from the data, not the estimator: TorchRL's ``MultiStep`` writes n-step rewards and
        ``steps_to_next_obs``, and TD(0) discounts the bootstrap by γⁿ
        (``torchrl_d2r.rl.transitions.to_training_data``).

        Raises:
            ValueError: TD(1) or TD(λ). They compute returns along the batch's time dimension, and the recipes
                (and any replay buffer sampling transitions) hand these losses flat batches of independently
                sampled transitions: there is no trajectory, so the "return" would mix unrelated transitions
                without a word.
            NotImplementedError: any other estimator (GAE, V-trace need a state-value network).
        """
        from torchrl.objectives.value import TD0Estimator, TD1Estimator, TDLambdaEstimator, ValueEstimatorBase

        value_type = value_type or self.default_value_estimator
        # TorchRL's LossModule also takes an estimator instance or class: the same TD(0)-only rule applies to them
        estimator = value_type if isinstance(value_type, ValueEstimatorBase) else None
        kind = type(value_type) if estimator is not None else value_type
        if isinstance(kind, type) and issubclass(kind, ValueEstimatorBase):
            value_type = {TD0Estimator: ValueEstimators.TD0, TD1Estimator: ValueEstimators.TD1,
                          TDLambdaEstimator: ValueEstimators.TDLambda}.get(kind, kind)
        if value_type in (ValueEstimators.TD1, ValueEstimators.TDLambda):
            raise ValueError(
                f"{type(self).__name__}: {value_type} is a trajectory estimator (returns accumulated along the "
                "batch's time dimension), but these losses train on flat batches of independently sampled "
                "transitions, which have no trajectory, so its targets would be wrong. Use ValueEstimators.TD0; "
                "for n-step returns, transform the data with torchrl's MultiStep (steps_to_next_obs) instead.")
        if value_type != ValueEstimators.TD0:
            raise NotImplementedError(f"{type(self).__name__} supports only ValueEstimators.TD0, got {value_type}.")
        self.value_type = value_type
        if estimator is not None:  # used as given (its gamma, its device)
            self._value_estimator = estimator
        else:
            hp = dict(default_value_kwargs(value_type))
            hp.update(hyperparams)
            hp.setdefault("value_network", None)
            self._value_estimator = TD0Estimator(**hp)
        self._value_estimator.set_keys(value=self.tensor_keys.state_action_value, reward=self.tensor_keys.reward,
                                       done=self.tensor_keys.done, terminated=self.tensor_keys.terminated)
        return self
