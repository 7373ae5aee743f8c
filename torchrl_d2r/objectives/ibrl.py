"""IBRL (Imitation Bootstrapped RL, Hu et al. 2024) as a TorchRL loss module and acting rule."""
from __future__ import annotations

import warnings

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type, step_mdp

from torchrl_d2r.objectives.td3 import EnsembleTD3Loss

__all__ = ["IBRLLoss", "IBRLActor"]


class IBRLLoss(EnsembleTD3Loss):
    """IBRL's TD3-style loss with a frozen imitation (BC) policy.

    Acting and bootstrapping both choose between two proposals — the RL actor's action and the BC
    policy's — by the Q-network's value, the higher one winning. The Q target at ``s'`` is

        y = r + γ (1 - terminated) · max( Q̄(s', ā_RL), Q̄(s', a_IL) ),

    where ā_RL = clamp(π̄(s') + clip(ε, ±noise_clip)), ε ~ N(0, policy_noise²), π̄ and Q̄ are the target
    networks, a_IL is the BC policy's action, and Q̄ is the minimum over ``num_min_qvalue_nets`` randomly
    chosen heads of the target ensemble (all heads by default: min(Q1, Q2) for IBRL's pixel Q-network; IBRL's
    state Q-network uses 10 heads and a random pair; both proposals use the same subset). The actor minimizes
    ``-min_h Q_h(s, π(s) + clipped noise)`` with the Q-network frozen; the BC policy never trains here
    (pre-train it with :class:`torchrl.objectives.BCLoss`). IBRL's defaults: noise 0.1 (``stddev_max``),
    clip 0.3 (``stddev_clip``), n-step 3 and γ 0.99 through :meth:`make_value_estimator`, Polyak τ = 0.01
    with :class:`torchrl.objectives.SoftUpdate`. Without the BC proposal this is
    :class:`~torchrl_d2r.objectives.EnsembleTD3Loss`, which it extends.

    The Q-network is one module for the whole ensemble (:func:`~torchrl_d2r.objectives.make_ensemble_qvalue`):
    it writes ``state_action_value`` of shape ``[..., num_heads]``.

    Deviation from IBRL: IBRL's target uses the actor in train mode (dropout on); dropout modules here
    follow the module's own train/eval state.

    Args:
        actor_network: the RL actor (deterministic, writes ``action``).
        qvalue_network: the Q ensemble.
        bc_actor_network: the frozen imitation policy (deterministic, writes ``action``).

    Keyword Args:
        Those of :class:`~torchrl_d2r.objectives.EnsembleTD3Loss`.
    """

    out_keys = [*EnsembleTD3Loss.out_keys, "bc_action_chosen"]

    def __init__(self, actor_network: TensorDictModule, qvalue_network: TensorDictModule,
                 bc_actor_network: TensorDictModule, **kwargs) -> None:
        super().__init__(actor_network, qvalue_network, **kwargs)
        # The BC policy is frozen: no functional params, no gradients, no target.
        self.bc_actor_network = bc_actor_network.requires_grad_(False)

    @torch.no_grad()
    def next_state_value(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """max(Q̄(s', ā_RL), Q̄(s', a_IL)) per sample, and the fraction where the BC proposal won."""
        next_td = step_mdp(tensordict, keep_other=False)
        target_actor, target_q = self._target_params()
        a_rl = self._smoothed_target_action(next_td, target_actor)
        a_il = self.bc_actor_network(next_td.select(*self.bc_actor_network.in_keys, strict=False).clone())[
            self.tensor_keys.action]
        if self.num_qvalue_heads is None:
            q_rl = self._q(next_td, a_rl, target_q)
            idx = self._subset(q_rl.shape[-1])
            v_rl = self._subset_min(q_rl, idx)
            v_il = self._subset_min(self._q(next_td, a_il, target_q), idx)
        else:  # only the subset's heads run; drawn where it was when all heads ran first (the same random stream)
            idx = self._subset(self.num_qvalue_heads)
            v_rl = self._q_heads(next_td, a_rl, target_q, idx).min(-1).values
            v_il = self._q_heads(next_td, a_il, target_q, idx).min(-1).values
        bc_wins = v_il > v_rl
        return torch.where(bc_wins, v_il, v_rl), {"bc_action_chosen": bc_wins.float().mean()}


class IBRLActor(TensorDictModuleBase):
    """IBRL's acting rule, usable as a collector's policy: the BC or the RL action, whichever the Q-network
    values more.

    Both proposals are scored by the (target) Q-network, min over heads. Greedy (``"ibrl"``): the higher Q wins;
    soft (``"ibrl_soft"``): sample from softmax(β·Q). Under exploration (``ExplorationType.RANDOM``, the
    collector default) the RL proposal gets Gaussian noise of std ``exploration_noise`` (IBRL: a constant
    0.1); under ``DETERMINISTIC`` it is the actor's mean. Writes ``action`` and ``ibrl_bc_chosen``.

    Args:
        loss: the :class:`IBRLLoss` whose networks and parameters it uses (kept in sync as training runs).

    Keyword Args:
        mode: ``"ibrl"`` or ``"ibrl_soft"``.
        beta: the soft variant's inverse temperature (IBRL: 10).
        exploration_noise: std of the RL proposal's noise when exploring.
        use_target_qvalue: score with the target Q-network (IBRL) or the online one.
        use_target_critic: the deprecated name of ``use_target_qvalue`` ("critic" names the VLM reward model
            in this project).
    """

    def __init__(self, loss: IBRLLoss, *, mode: str = "ibrl", beta: float = 10.0, exploration_noise: float = 0.1,
                 use_target_qvalue: bool = True, use_target_critic: bool | None = None) -> None:
        super().__init__()
        if use_target_critic is not None:
            warnings.warn("IBRLActor(use_target_critic=...) is deprecated: pass use_target_qvalue=...",
                          DeprecationWarning, stacklevel=2)
            use_target_qvalue = use_target_critic
        if mode not in ("ibrl", "ibrl_soft"):
            raise ValueError(f"IBRLActor: mode must be 'ibrl' or 'ibrl_soft', got {mode!r}.")
        self.loss = loss
        self.mode = mode
        self.beta = beta
        self.exploration_noise = exploration_noise
        self.use_target_qvalue = use_target_qvalue
        self.in_keys = list(dict.fromkeys([*loss.actor_network.in_keys, *loss.bc_actor_network.in_keys]))
        self.out_keys = [loss.tensor_keys.action, "ibrl_bc_chosen"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss = self.loss
        a_rl = loss.actor_action(tensordict)
        if exploration_type() != ExplorationType.DETERMINISTIC and self.exploration_noise > 0:
            a_rl = (a_rl + torch.randn_like(a_rl) * self.exploration_noise).clamp(loss.min_action, loss.max_action)
        a_il = loss.bc_actor_network(tensordict.select(*loss.bc_actor_network.in_keys, strict=False).clone())[
            loss.tensor_keys.action]
        q = torch.stack([loss.qvalues(tensordict, a, target=self.use_target_qvalue).min(-1).values
                         for a in (a_rl, a_il)], -1)  # [..., 2]
        if self.mode == "ibrl":
            choose_bc = q[..., 1] > q[..., 0]
        else:
            choose_bc = torch.distributions.Categorical(logits=self.beta * q).sample().bool()
        action = torch.where(choose_bc.unsqueeze(-1), a_il, a_rl)
        tensordict.set(loss.tensor_keys.action, action)
        tensordict.set("ibrl_bc_chosen", choose_bc.unsqueeze(-1))
        return tensordict
