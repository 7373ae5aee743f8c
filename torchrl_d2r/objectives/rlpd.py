"""RLPD (Ball et al. 2023) as a TorchRL loss module: SAC with a LayerNorm Q ensemble and random-subset targets."""
from __future__ import annotations

import math
import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule, dispatch
from torchrl.data import TensorSpec
from torchrl.envs.utils import step_mdp
from torchrl.objectives.utils import distance_loss

from torchrl_d2r.objectives.common import EnsembleCriticLoss

__all__ = ["RLPDLoss"]


class RLPDLoss(EnsembleCriticLoss):
    """RLPD's soft actor-critic loss.

    - Critic: an ensemble of ``num_qvalue_nets`` (10) LayerNorm Q-heads
      (:func:`~torchrl_d2r.objectives.make_ensemble_qvalue`); every head regresses on

        y = r + γ (1 - terminated) · ( min_{h ∈ S} Q̄_h(s', a') - α log π(a'|s') · [backup_entropy] ),

      with a' ~ π(·|s') and S a random subset of ``num_min_qvalue_nets`` (2) target heads, drawn per update.
    - Actor: minimizes ``α log π(a|s) - mean_h Q_h(s, a)``, a ~ π(·|s) (reparametrized), Q-network frozen.
    - Temperature: ``log α`` is learned towards ``target_entropy`` (RLPD: -|A|/2), from ``alpha_init`` (1.0).

    The 50/50 demo/online batch comes from :class:`torchrl.data.OfflineToOnlineReplayBuffer`, and the high
    update-to-data ratio (20) from the training loop (several Q updates per env step), as in RLPD.
    γ (0.99) goes through :meth:`make_value_estimator`; targets through :class:`~torchrl.objectives.SoftUpdate`
    (τ = 0.005).

    Deviation from RLPD: RLPD updates the actor and temperature once per block of UTD Q updates; here
    each loss call returns all three losses and the training loop decides which to step.

    Args:
        actor_network: a probabilistic actor (e.g. :func:`~torchrl_d2r.objectives.make_tanh_normal_actor`).
        qvalue_network: the Q ensemble.

    Keyword Args:
        action_spec / bounds: action bounds (one of them; used for ``target_entropy``).
        num_min_qvalue_nets: size of the random target subset.
        backup_entropy: include the entropy term in the target (RLPD default True; its README sets False for
            Adroit/AntMaze, and pixel RLPD uses False).
        alpha_init: initial temperature.
        fixed_alpha: do not learn α.
        target_entropy: ``"auto"`` = -|A|/2.
        loss_function: ``"l2"`` etc.
    """

    out_keys = ["loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy", "pred_value", "target_value",
                "state_action_value_actor"]

    actor_network: ProbabilisticTensorDictSequential
    qvalue_network: TensorDictModule
    actor_network_params: TensorDictParams
    qvalue_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: TensorDictModule,
        *,
        action_spec: TensorSpec | None = None,
        bounds: tuple | None = None,
        num_min_qvalue_nets: int = 2,
        backup_entropy: bool = True,
        alpha_init: float = 1.0,
        fixed_alpha: bool = False,
        target_entropy: float | str = "auto",
        loss_function: str = "l2",
        delay_qvalue: bool = True,
        gamma: float | None = None,
        reduction: str = "mean",
    ) -> None:
        super().__init__(actor_network, qvalue_network, action_spec=action_spec, bounds=bounds, delay_actor=False,
                         delay_qvalue=delay_qvalue, loss_function=loss_function, gamma=gamma, reduction=reduction)
        action_dim = int(self.min_action.numel())
        self.num_min_qvalue_nets = num_min_qvalue_nets
        self.backup_entropy = backup_entropy
        self.fixed_alpha = fixed_alpha
        log_alpha = torch.tensor(math.log(alpha_init))
        if fixed_alpha:
            self.register_buffer("log_alpha", log_alpha)
        else:
            self.log_alpha = torch.nn.Parameter(log_alpha)
        self.target_entropy = -action_dim / 2 if target_entropy == "auto" else float(target_entropy)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    def _sample(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """a ~ π(·|s) (reparametrized) and log π(a|s)."""
        with self.actor_network_params.to_module(self.actor_network):
            dist = self.actor_network.get_dist(td.select(*self.actor_network.in_keys, strict=False))
        action = dist.rsample()
        return action, dist.log_prob(action)

    def _subset(self, num_heads: int) -> torch.Tensor:
        return torch.randperm(num_heads)[: min(self.num_min_qvalue_nets, num_heads)]

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        action, log_prob = self._sample(tensordict)
        q = self._q(tensordict, action, self.qvalue_network_params.detach())
        loss = self.alpha.detach() * log_prob - q.mean(-1)
        return self._reduce_loss(loss, tensordict), {"state_action_value_actor": q.detach(),
                                                     "log_prob": log_prob.detach()}

    def value_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        td = tensordict.clone(False)
        target_q = getattr(self, "target_qvalue_network_params", self.qvalue_network_params)
        with torch.no_grad():
            next_td = step_mdp(td, keep_other=False)
            next_action, next_log_prob = self._sample(next_td)
            if self.num_qvalue_heads is None:
                q_next = self._q(next_td, next_action, target_q)
                next_value = q_next[..., self._subset(q_next.shape[-1])].min(-1).values
            else:  # only the subset's heads run (the subset drawn after the actor's sample, as before)
                next_value = self._q_heads(next_td, next_action, target_q,
                                           self._subset(self.num_qvalue_heads)).min(-1).values
            if self.backup_entropy:
                next_value = next_value - self.alpha * next_log_prob
        td.set(("next", self.tensor_keys.state_action_value), next_value.unsqueeze(-1))
        target = self.value_estimator.value_estimate(td).squeeze(-1)
        pred = self._q(td, td.get(self.tensor_keys.action), self.qvalue_network_params)
        loss = distance_loss(pred, target.unsqueeze(-1).expand_as(pred), loss_function=self.loss_function).sum(-1)
        td_error = (pred.detach() - target.detach().unsqueeze(-1)).pow(2).max(-1).values
        return self._reduce_loss(loss, tensordict), {"pred_value": pred.detach(), "target_value": target.detach(),
                                                     "td_error": td_error}

    def alpha_loss(self, log_prob: torch.Tensor) -> torch.Tensor:
        if self.fixed_alpha:
            return torch.zeros((), device=log_prob.device)
        return -(self.log_alpha * (log_prob + self.target_entropy).detach()).mean()

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss_actor, meta_actor = self.actor_loss(tensordict)
        loss_qvalue, meta_value = self.value_loss(tensordict)
        self._write_priority(tensordict, meta_value.pop("td_error"))
        log_prob = meta_actor.pop("log_prob")
        return TensorDict(loss_actor=loss_actor, loss_qvalue=loss_qvalue, loss_alpha=self.alpha_loss(log_prob),
                          alpha=self.alpha.detach(), entropy=-log_prob.mean(), **meta_actor, **meta_value)
