"""IBRL (Imitation Bootstrapped RL, Hu et al. 2024) as a TorchRL loss module and acting rule."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, TensorDictModuleBase, dispatch
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type, step_mdp
from torchrl.objectives.utils import _GAMMA_LMBDA_DEPREC_ERROR, distance_loss

from torchrl_d2r.objectives.common import EnsembleCriticLoss, action_bounds

__all__ = ["IBRLLoss", "IBRLActor"]


class IBRLLoss(EnsembleCriticLoss):
    """IBRL's TD3-style loss with a frozen imitation (BC) policy.

    Acting and bootstrapping both choose between two proposals — the RL actor's action and the BC
    policy's — by the critic's value, the higher one winning. The Q target at ``s'`` is

        y = r + γ (1 - terminated) · max( Q̄(s', ā_RL), Q̄(s', a_IL) ),

    where ā_RL = clamp(π̄(s') + clip(ε, ±noise_clip)), ε ~ N(0, policy_noise²), π̄ and Q̄ are the target
    networks, a_IL is the BC policy's action, and Q̄ is the minimum over ``num_min_qvalue_nets`` randomly
    chosen heads of the target ensemble (all heads by default: min(Q1, Q2) for IBRL's pixel critic; IBRL's
    state critic uses 10 heads and a random pair). The actor minimizes ``-min_h Q_h(s, π(s) + clipped
    noise)`` with the critic frozen; the BC policy never trains here (pre-train it with
    :class:`torchrl.objectives.BCLoss`). IBRL's defaults: noise 0.1 (``stddev_max``), clip 0.3
    (``stddev_clip``), n-step 3 and γ 0.99 through :meth:`make_value_estimator`, Polyak τ = 0.01 with
    :class:`torchrl.objectives.SoftUpdate`.

    The critic is one module for the whole ensemble (:func:`~torchrl_d2r.objectives.make_ensemble_qvalue`):
    it writes ``state_action_value`` of shape ``[..., num_heads]``.

    Deviation from IBRL: IBRL's target uses the actor in train mode (dropout on); dropout modules here
    follow the module's own train/eval state.

    Args:
        actor_network: the RL actor (deterministic, writes ``action``).
        qvalue_network: the Q ensemble.
        bc_actor_network: the frozen imitation policy (deterministic, writes ``action``).

    Keyword Args:
        action_spec / bounds: the action bounds (one of the two).
        num_min_qvalue_nets: heads in the random subset the target takes the min over (None: all).
        policy_noise: target policy smoothing noise σ.
        noise_clip: its clip.
        actor_noise: add clipped noise to the actor's action in the actor loss (IBRL: yes).
        loss_function: ``"l2"``, ``"l1"`` or ``"smooth_l1"``.
        delay_actor, delay_qvalue: keep target networks.
    """

    out_keys = ["loss_actor", "loss_qvalue", "pred_value", "state_action_value_actor", "next_state_value",
                "target_value", "bc_action_chosen"]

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
        bc_actor_network: TensorDictModule,
        *,
        action_spec: TensorSpec | None = None,
        bounds: tuple | None = None,
        num_min_qvalue_nets: int | None = None,
        policy_noise: float = 0.1,
        noise_clip: float = 0.3,
        actor_noise: bool = True,
        loss_function: str = "l2",
        delay_actor: bool = True,
        delay_qvalue: bool = True,
        gamma: float | None = None,
        reduction: str = "mean",
    ) -> None:
        if gamma is not None:
            raise TypeError(_GAMMA_LMBDA_DEPREC_ERROR)
        super().__init__()
        self._in_keys = None
        self.convert_to_functional(actor_network, "actor_network", create_target_params=delay_actor)
        self.convert_to_functional(qvalue_network, "qvalue_network", create_target_params=delay_qvalue)
        # The BC policy is frozen: no functional params, no gradients, no target.
        self.bc_actor_network = bc_actor_network.requires_grad_(False)
        low, high = action_bounds(action_spec, bounds)
        self.register_buffer("min_action", low)
        self.register_buffer("max_action", high)
        self.num_min_qvalue_nets = num_min_qvalue_nets
        self.policy_noise = policy_noise
        self.noise_clip = noise_clip
        self.actor_noise = actor_noise
        self.loss_function = loss_function
        self.reduction = reduction

    # ---- pieces ---------------------------------------------------------------------------------
    def _noise(self, like: torch.Tensor) -> torch.Tensor:
        return (torch.randn_like(like) * self.policy_noise).clamp(-self.noise_clip, self.noise_clip)

    def _act(self, td: TensorDictBase, params) -> torch.Tensor:
        with params.to_module(self.actor_network):
            return self.actor_network(td.select(*self.actor_network.in_keys, strict=False))[self.tensor_keys.action]

    def _subset_min(self, q: torch.Tensor, idx: torch.Tensor | None) -> torch.Tensor:
        return (q if idx is None else q[..., idx]).min(-1).values

    def _subset(self, num_heads: int) -> torch.Tensor | None:
        if self.num_min_qvalue_nets is None or self.num_min_qvalue_nets >= num_heads:
            return None
        return torch.randperm(num_heads)[: self.num_min_qvalue_nets]

    # ---- losses ---------------------------------------------------------------------------------
    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """``-min_h Q_h(s, π(s) + clipped noise)`` with the critic's parameters detached."""
        action = self._act(tensordict, self.actor_network_params)
        if self.actor_noise:
            action = (action + self._noise(action)).clamp(self.min_action, self.max_action)
        q = self._q(tensordict, action, self.qvalue_network_params.detach())
        q_min = q.min(-1).values
        loss = self._reduce_loss(-q_min, tensordict)
        return loss, {"state_action_value_actor": q.detach()}

    @torch.no_grad()
    def next_state_value(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """max(Q̄(s', ā_RL), Q̄(s', a_IL)) and whether the BC proposal won, per sample."""
        next_td = step_mdp(tensordict, keep_other=False)
        target_actor = getattr(self, "target_actor_network_params", self.actor_network_params)
        target_q = getattr(self, "target_qvalue_network_params", self.qvalue_network_params)
        a_rl = self._act(next_td, target_actor)
        a_rl = (a_rl + self._noise(a_rl)).clamp(self.min_action, self.max_action)
        a_il = self.bc_actor_network(next_td.select(*self.bc_actor_network.in_keys, strict=False).clone())[
            self.tensor_keys.action]
        q_rl = self._q(next_td, a_rl, target_q)
        idx = self._subset(q_rl.shape[-1])
        v_rl = self._subset_min(q_rl, idx)
        v_il = self._subset_min(self._q(next_td, a_il, target_q), idx)
        bc_wins = v_il > v_rl
        return torch.where(bc_wins, v_il, v_rl), bc_wins

    def value_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """Every head regresses on the IBRL target."""
        td = tensordict.clone(False)
        next_value, bc_wins = self.next_state_value(td)
        td.set(("next", self.tensor_keys.state_action_value), next_value.unsqueeze(-1))
        target = self.value_estimator.value_estimate(td).squeeze(-1)  # [...]
        pred = self._q(td, td.get(self.tensor_keys.action), self.qvalue_network_params)  # [..., H]
        loss = distance_loss(pred, target.unsqueeze(-1).expand_as(pred), loss_function=self.loss_function).sum(-1)
        td_error = (pred.detach() - target.unsqueeze(-1)).pow(2).max(-1).values
        loss = self._reduce_loss(loss, tensordict)
        return loss, {"pred_value": pred.detach(), "next_state_value": next_value, "target_value": target.detach(),
                      "bc_action_chosen": bc_wins.float().mean(), "td_error": td_error}

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss_actor, meta_actor = self.actor_loss(tensordict)
        loss_qvalue, meta_value = self.value_loss(tensordict)
        meta_value.pop("td_error")
        return TensorDict(loss_actor=loss_actor, loss_qvalue=loss_qvalue, **meta_actor, **meta_value)


class IBRLActor(TensorDictModuleBase):
    """IBRL's acting rule, usable as a collector's policy: the BC or the RL action, whichever the critic
    values more.

    Both proposals are scored by the (target) critic, min over heads. Greedy (``"ibrl"``): the higher Q wins;
    soft (``"ibrl_soft"``): sample from softmax(β·Q). Under exploration (``ExplorationType.RANDOM``, the
    collector default) the RL proposal gets Gaussian noise of std ``exploration_noise`` (IBRL: a constant
    0.1); under ``DETERMINISTIC`` it is the actor's mean. Writes ``action`` and ``ibrl_bc_chosen``.

    Args:
        loss: the :class:`IBRLLoss` whose networks and parameters it uses (kept in sync as training runs).

    Keyword Args:
        mode: ``"ibrl"`` or ``"ibrl_soft"``.
        beta: the soft variant's inverse temperature (IBRL: 10).
        exploration_noise: std of the RL proposal's noise when exploring.
        use_target_critic: score with the target critic (IBRL) or the online one.
    """

    def __init__(self, loss: IBRLLoss, *, mode: str = "ibrl", beta: float = 10.0, exploration_noise: float = 0.1,
                 use_target_critic: bool = True) -> None:
        super().__init__()
        if mode not in ("ibrl", "ibrl_soft"):
            raise ValueError(f"IBRLActor: mode must be 'ibrl' or 'ibrl_soft', got {mode!r}.")
        self.loss = loss
        self.mode = mode
        self.beta = beta
        self.exploration_noise = exploration_noise
        self.use_target_critic = use_target_critic
        self.in_keys = list(dict.fromkeys([*loss.actor_network.in_keys, *loss.bc_actor_network.in_keys]))
        self.out_keys = [loss.tensor_keys.action, "ibrl_bc_chosen"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss = self.loss
        a_rl = loss._act(tensordict, loss.actor_network_params)
        if exploration_type() != ExplorationType.DETERMINISTIC and self.exploration_noise > 0:
            a_rl = (a_rl + torch.randn_like(a_rl) * self.exploration_noise).clamp(loss.min_action, loss.max_action)
        a_il = loss.bc_actor_network(tensordict.select(*loss.bc_actor_network.in_keys, strict=False).clone())[
            loss.tensor_keys.action]
        params = getattr(loss, "target_qvalue_network_params", None) if self.use_target_critic else None
        params = params if params is not None else loss.qvalue_network_params
        q = torch.stack([loss._q(tensordict, a, params).min(-1).values for a in (a_rl, a_il)], -1)  # [..., 2]
        if self.mode == "ibrl":
            choose_bc = q[..., 1] > q[..., 0]
        else:
            choose_bc = torch.distributions.Categorical(logits=self.beta * q).sample().bool()
        action = torch.where(choose_bc.unsqueeze(-1), a_il, a_rl)
        tensordict.set(loss.tensor_keys.action, action)
        tensordict.set("ibrl_bc_chosen", choose_bc.unsqueeze(-1))
        return tensordict
