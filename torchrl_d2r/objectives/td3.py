"""TD3 with a Q ensemble: IBRL's actor and Q ensemble without the imitation policy."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torchrl.data import TensorSpec
from torchrl.envs.utils import step_mdp
from torchrl.objectives.utils import distance_loss

from torchrl_d2r.objectives.common import EnsembleCriticLoss

__all__ = ["EnsembleTD3Loss", "ACTOR_CLAMPS", "straight_through_clamp"]

ACTOR_CLAMPS = ("straight_through", "hard")


def straight_through_clamp(x: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """``clamp(x, low, high)`` in the forward pass, the identity in the backward pass (IBRL's
    ``TruncatedNormal._clamp``): the gradient still reaches actions pushed past a bound, where a hard clamp
    gives none — and scripted demos sit at ±1 in many action components."""
    return x + (x.clamp(low, high) - x).detach()


class EnsembleTD3Loss(EnsembleCriticLoss):
    """TD3 on a Q ensemble whose target takes the min over a random subset of heads.

    This is the agent of the IBRL repository (``rl/q_agent.py`` with ``act_method="rl"``), which its
    MetaWorld "RLPD" baseline trains with a 50/50 demo/online batch — the RLPD the Demo2Reward paper ran in
    simulation. The Q target at ``s'`` is

        y = r + γ (1 - terminated) · Q̄(s', ā),   ā = clamp(π̄(s') + clip(ε, ±noise_clip)),  ε ~ N(0, σ²),

    with π̄, Q̄ the target networks and Q̄ the minimum over ``num_min_qvalue_nets`` randomly chosen heads of
    the target ensemble (all heads by default). The actor minimizes ``-min_h Q_h(s, π(s) + clipped noise)``
    with the Q-network frozen. :class:`torchrl.objectives.TD3Loss` takes the min over all its Q copies; the
    random-subset min of IBRL's 10-head state Q-network is why this class exists.

    With ``bc_coef`` λ > 0 the actor also imitates the demonstrations in the batch (the IBRL repo's
    ``add_bc_loss``, its RFT regulariser, and TD3+BC's idea): ``loss_actor_bc = λ · mean over demo rows of
    ‖π(s) − a_demo‖²``, the rows flagged by the ``is_demo`` key. This is **RLPD+BC**, a documented deviation
    from the RLPD the paper ran: in the paper's setting (one reward at the fixed last step, no early
    termination) the TD3 actor alone never follows the demos through the approach phase, so their value never
    propagates back (docs/experiments/reward-hacking.md).

    With ``actor_q_norm`` α the Q term is scaled by ``α / mean|min_h Q_h|`` (detached), TD3+BC's normalisation
    (Fujimoto & Gu, 2021, α = 2.5 with λ = 1): the imitation term then keeps its weight against a Q whose scale
    grows with the returns, as it does under a reward paid at every step.

    The Q-network is one module for the whole ensemble (:func:`~torchrl_d2r.objectives.make_ensemble_qvalue`):
    it writes ``state_action_value`` of shape ``[..., num_heads]``.

    Args:
        actor_network: the actor (deterministic, writes ``action``).
        qvalue_network: the Q ensemble.

    Keyword Args:
        action_spec / bounds: the action bounds (one of the two).
        num_min_qvalue_nets: heads in the random subset the target takes the min over (None: all).
        policy_noise: target policy smoothing noise σ (IBRL: 0.1, ``stddev_max``).
        noise_clip: its clip (IBRL: 0.3, ``stddev_clip``).
        actor_noise: add clipped noise to the actor's action in the actor loss (IBRL: yes).
        actor_clamp: how the noisy action is kept in bounds in the actor loss: ``"straight_through"`` (the
            IBRL repo's) or ``"hard"`` (``torch.clamp``: no gradient past a bound; runs before 2026-12-16).
        bc_coef: λ of the imitation term on demo rows (0: none, the paper's RLPD).
        actor_q_norm: TD3+BC's α: the actor's Q term becomes ``-α · Q / mean|Q|`` (None: unnormalised, ``-Q``).
        loss_function: ``"l2"``, ``"l1"`` or ``"smooth_l1"``.
        delay_actor, delay_qvalue: keep target networks.

    Examples:
        >>> from torchrl.data import Bounded
        >>> from torchrl_d2r.objectives import EnsembleTD3Loss, make_deterministic_actor, make_ensemble_qvalue
        >>> spec = Bounded(-1, 1, (4,))
        >>> loss = EnsembleTD3Loss(make_deterministic_actor(39, spec), make_ensemble_qvalue(39, 4),
        ...                        action_spec=spec, num_min_qvalue_nets=2)
        >>> _ = loss.make_value_estimator(gamma=0.99)
    """

    @dataclass
    class _AcceptedKeys(EnsembleCriticLoss._AcceptedKeys):
        """Tensordict keys, configurable with ``set_keys(name=key)``: those of
        :class:`~torchrl_d2r.objectives.common.EnsembleCriticLoss` and

        Attributes:
            is_demo: boolean flag of demonstration rows (read only with ``bc_coef > 0``). Defaults to
                ``"is_demo"``.
        """

        is_demo: NestedKey = "is_demo"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    out_keys = ["loss_actor", "loss_qvalue", "pred_value", "state_action_value_actor", "next_state_value",
                "target_value"]

    actor_network: TensorDictModule
    qvalue_network: TensorDictModule
    actor_network_params: TensorDictParams
    qvalue_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: TensorDictModule,
        qvalue_network: TensorDictModule,
        *,
        action_spec: TensorSpec | None = None,
        bounds: tuple | None = None,
        num_min_qvalue_nets: int | None = None,
        policy_noise: float = 0.1,
        noise_clip: float = 0.3,
        actor_noise: bool = True,
        actor_clamp: str = "hard",
        bc_coef: float = 0.0,
        actor_q_norm: float | None = None,
        loss_function: str = "l2",
        delay_actor: bool = True,
        delay_qvalue: bool = True,
        gamma: float | None = None,
        reduction: str = "mean",
    ) -> None:
        super().__init__(actor_network, qvalue_network, action_spec=action_spec, bounds=bounds,
                         delay_actor=delay_actor, delay_qvalue=delay_qvalue, loss_function=loss_function,
                         gamma=gamma, reduction=reduction)
        self.num_min_qvalue_nets = num_min_qvalue_nets
        self.policy_noise = policy_noise
        self.noise_clip = noise_clip
        self.actor_noise = actor_noise
        if actor_clamp not in ACTOR_CLAMPS:
            raise ValueError(f"actor_clamp={actor_clamp!r}: use one of {ACTOR_CLAMPS}.")
        if bc_coef < 0:
            raise ValueError(f"bc_coef={bc_coef} must be >= 0 (0: no imitation term).")
        if actor_q_norm is not None and actor_q_norm <= 0:
            raise ValueError(f"actor_q_norm={actor_q_norm} must be > 0 (TD3+BC: 2.5), or None for no normalisation.")
        self.actor_clamp = actor_clamp
        self.bc_coef = float(bc_coef)
        self.actor_q_norm = None if actor_q_norm is None else float(actor_q_norm)

    # ---- pieces ---------------------------------------------------------------------------------
    def _noise(self, like: torch.Tensor) -> torch.Tensor:
        return (torch.randn_like(like) * self.policy_noise).clamp(-self.noise_clip, self.noise_clip)

    def actor_action(self, td: TensorDictBase) -> torch.Tensor:
        """The trained actor's action in ``td``'s states (no exploration noise): the public path for acting rules
        (IBRL's actor) and diagnostics."""
        return self._act(td, self.actor_network_params)

    def _act(self, td: TensorDictBase, params) -> torch.Tensor:
        with params.to_module(self.actor_network):
            return self.actor_network(td.select(*self.actor_network.in_keys, strict=False))[self.tensor_keys.action]

    def _subset_min(self, q: torch.Tensor, idx: torch.Tensor | None) -> torch.Tensor:
        return (q if idx is None else q[..., idx]).min(-1).values

    def _subset(self, num_heads: int) -> torch.Tensor | None:
        if self.num_min_qvalue_nets is None or self.num_min_qvalue_nets >= num_heads:
            return None
        return torch.randperm(num_heads)[: self.num_min_qvalue_nets]

    def _target_params(self):
        return (getattr(self, "target_actor_network_params", self.actor_network_params),
                getattr(self, "target_qvalue_network_params", self.qvalue_network_params))

    def _smoothed_target_action(self, next_td: TensorDictBase, target_actor) -> torch.Tensor:
        a = self._act(next_td, target_actor)
        return (a + self._noise(a)).clamp(self.min_action, self.max_action)

    @property
    def in_keys(self):
        keys = super().in_keys
        return keys + [self.tensor_keys.is_demo] if self.bc_coef > 0 else keys

    @in_keys.setter
    def in_keys(self, values):
        self._in_keys = values

    # ---- losses ---------------------------------------------------------------------------------
    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """``-min_h Q_h(s, π(s) + clipped noise)`` with the Q-network's parameters detached; with ``bc_coef``
        also the imitation term on demo rows (``loss_actor_bc`` in the extra outputs); with ``actor_q_norm`` the Q
        term is divided by the batch's mean |Q| (detached) and multiplied by α."""
        policy_action = self._act(tensordict, self.actor_network_params)
        action = policy_action
        if self.actor_noise:
            action = action + self._noise(action)
            if self.actor_clamp == "straight_through":
                action = straight_through_clamp(action, self.min_action, self.max_action)
            else:
                action = action.clamp(self.min_action, self.max_action)
        q = self._q(tensordict, action, self.qvalue_network_params.detach())
        q_min = q.min(-1).values
        loss = self._reduce_loss(-q_min, tensordict)
        if self.actor_q_norm is not None:
            # a batch whose Q is exactly 0 (an untrained Q-network on zero rewards) keeps a finite scale
            loss = loss * (self.actor_q_norm / q_min.detach().abs().mean().clamp_min(1e-6))
        extra = {"state_action_value_actor": q.detach()}
        if self.bc_coef > 0:
            extra["loss_actor_bc"] = self.bc_coef * self._bc_loss(tensordict, policy_action)
        return loss, extra

    def _bc_loss(self, tensordict: TensorDictBase, policy_action: torch.Tensor) -> torch.Tensor:
        key = self.tensor_keys.is_demo
        flag = tensordict.get(key, None)
        if flag is None:
            raise KeyError(f"{type(self).__name__}(bc_coef={self.bc_coef}) needs the demo flag {key!r} in the "
                           "batch: store it with every transition (True for demos, False for online data), or "
                           f"point set_keys(is_demo=...) at your flag, or use bc_coef=0.")
        demo = flag.reshape(policy_action.shape[:-1]).bool()
        sq = (policy_action - tensordict.get(self.tensor_keys.action)).pow(2).sum(-1)
        # a batch with no demo row contributes 0 (and a gradient of 0), not NaN
        return (sq * demo).sum() / demo.sum().clamp_min(1)

    @torch.no_grad()
    def next_state_value(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """Q̄(s', ā) (min over a random subset of target heads) per sample, and extra outputs (none here)."""
        next_td = step_mdp(tensordict, keep_other=False)
        target_actor, target_q = self._target_params()
        action = self._smoothed_target_action(next_td, target_actor)
        if self.num_qvalue_heads is None:
            q = self._q(next_td, action, target_q)
            return self._subset_min(q, self._subset(q.shape[-1])), {}
        # the subset is drawn after the noise, as when all heads ran first: the same random stream
        return self._q_heads(next_td, action, target_q, self._subset(self.num_qvalue_heads)).min(-1).values, {}

    def value_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """Every head regresses on the same target."""
        td = tensordict.clone(False)
        next_value, extra = self.next_state_value(td)
        td.set(("next", self.tensor_keys.state_action_value), next_value.unsqueeze(-1))
        target = self.value_estimator.value_estimate(td).squeeze(-1)  # [...]
        pred = self._q(td, td.get(self.tensor_keys.action), self.qvalue_network_params)  # [..., H]
        loss = distance_loss(pred, target.unsqueeze(-1).expand_as(pred), loss_function=self.loss_function).sum(-1)
        td_error = (pred.detach() - target.unsqueeze(-1)).pow(2).max(-1).values
        loss = self._reduce_loss(loss, tensordict)
        return loss, {"pred_value": pred.detach(), "next_state_value": next_value, "target_value": target.detach(),
                      **extra, "td_error": td_error}

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss_actor, meta_actor = self.actor_loss(tensordict)
        loss_qvalue, meta_value = self.value_loss(tensordict)
        self._write_priority(tensordict, meta_value.pop("td_error"))
        return TensorDict(loss_actor=loss_actor, loss_qvalue=loss_qvalue, **meta_actor, **meta_value)
