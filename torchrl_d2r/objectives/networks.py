"""Network factories for IBRL and RLPD: MLP actors, ensembles of LayerNorm Q-heads, the DrQ encoder."""
from __future__ import annotations

import math

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import Actor, ProbabilisticActor, TanhNormal

__all__ = [
    "INITS",
    "EnsembleLinear",
    "EnsembleQMLP",
    "make_ensemble_qvalue",
    "make_deterministic_actor",
    "make_tanh_normal_actor",
    "DrQEncoder",
    "RandomShift",
    "make_pixel_encoder",
    "with_pixel_encoder",
]


INITS = ("uniform", "orthogonal")
"""Weight initialisations: ``uniform`` is torch's ``nn.Linear`` default (U(±1/√fan_in) on weights and
biases); ``orthogonal`` is the IBRL repo's ``orth_weight_init`` (orthogonal weights, zero biases). What each
does to the early Q targets under the pessimistic min is measured in docs/experiments/reward-hacking.md
("Demo value propagation")."""


def _check_init(init: str) -> None:
    if init not in INITS:
        raise ValueError(f"init={init!r}: use one of {INITS}.")


def orthogonal_init_(module: nn.Module) -> nn.Module:
    """In place: orthogonal weights and zero biases for every ``nn.Linear`` and :class:`EnsembleLinear` in
    ``module`` (IBRL's ``orth_weight_init``). Returns ``module``."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.orthogonal_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, EnsembleLinear):
            for h in range(m.weight.shape[0]):
                # each head's [in, out] matrix is nn.Linear's [out, in] weight transposed
                w = torch.empty(m.weight.shape[2], m.weight.shape[1])
                nn.init.orthogonal_(w)
                m.weight.data[h].copy_(w.T)
            nn.init.zeros_(m.bias)
    return module


class EnsembleLinear(nn.Module):
    """``num_heads`` independent linear layers applied at once (one batched matmul)."""

    def __init__(self, num_heads: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num_heads, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(num_heads, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Each head's weight and bias uniform in ±1/√in_features (``nn.Linear``'s default range). TorchRL's
        ``reset_parameters_recursive`` calls it, as it calls ``nn.Linear.reset_parameters``: a network built
        with ``init="orthogonal"`` is reset to this default, as its ``nn.Linear`` layers are to theirs."""
        bound = 1 / math.sqrt(self.weight.shape[1])
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: [H, N, in]
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleQMLP(nn.Module):
    """An ensemble of Q-functions Q_h(s, a), h = 1..H, as one module: ``[..., obs] x [..., act] -> [..., H]``.

    Each head is an MLP with LayerNorm after every hidden linear layer and before the ReLU (RLPD's
    ``critic_layer_norm``; IBRL's Q-networks are LayerNorm MLPs too).

    Args:
        obs_dim: observation (or embedding) size.
        action_dim: action size.

    Keyword Args:
        num_heads: ensemble size (RLPD 10; IBRL's pixel Q-networks 2).
        hidden: hidden layer sizes.
        layer_norm: LayerNorm in the hidden layers.
        init: ``"uniform"`` (torch's default) or ``"orthogonal"`` (IBRL's; see :data:`INITS`).
    """

    def __init__(self, obs_dim: int, action_dim: int, *, num_heads: int = 10, hidden: tuple[int, ...] = (256, 256),
                 layer_norm: bool = True, init: str = "uniform") -> None:
        _check_init(init)
        super().__init__()
        self.num_heads = num_heads
        sizes = [obs_dim + action_dim, *hidden]
        self.linears = nn.ModuleList(EnsembleLinear(num_heads, a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.norms = nn.ModuleList(nn.LayerNorm(b) if layer_norm else nn.Identity() for b in sizes[1:])
        self.out = EnsembleLinear(num_heads, sizes[-1], 1)
        if init == "orthogonal":
            orthogonal_init_(self)

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([observation, action], -1)
        batch = x.shape[:-1]
        # the heads present: all of them, or a subset when a loss swaps in sliced parameters (a target's pair)
        x = x.reshape(1, -1, x.shape[-1]).expand(self.out.weight.shape[0], -1, -1)
        for linear, norm in zip(self.linears, self.norms):
            x = torch.relu(norm(linear(x)))
        q = self.out(x).squeeze(-1)  # [H, N]
        return q.transpose(0, 1).reshape(*batch, q.shape[0])


def make_ensemble_qvalue(obs_dim: int, action_dim: int, *, obs_key="observation", num_heads: int = 10,
                         hidden: tuple[int, ...] = (256, 256), layer_norm: bool = True,
                         init: str = "uniform") -> TensorDictModule:
    """The Q ensemble as a ``TensorDictModule`` writing ``state_action_value`` of shape ``[..., H]``
    (``init``: see :data:`INITS`)."""
    return TensorDictModule(
        EnsembleQMLP(obs_dim, action_dim, num_heads=num_heads, hidden=hidden, layer_norm=layer_norm, init=init),
        in_keys=[obs_key, "action"], out_keys=["state_action_value"],
    )


def _mlp(in_dim: int, out_dim: int, hidden: tuple[int, ...], layer_norm: bool, dropout: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h)]
        if layer_norm:
            layers += [nn.LayerNorm(h)]
        layers += [nn.ReLU()]
        if dropout:
            layers += [nn.Dropout(dropout)]
        in_dim = h
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


def make_deterministic_actor(obs_dim: int, action_spec: Bounded, *, obs_key="observation",
                             hidden: tuple[int, ...] = (256, 256), layer_norm: bool = True,
                             dropout: float = 0.0, init: str = "uniform") -> Actor:
    """A tanh MLP actor (IBRL's RL actor and BC policy; IBRL uses 2x1024, dropout 0 for MetaWorld;
    ``init``: see :data:`INITS`)."""
    _check_init(init)
    net = nn.Sequential(_mlp(obs_dim, action_spec.shape[-1], hidden, layer_norm, dropout), nn.Tanh())
    if init == "orthogonal":
        orthogonal_init_(net)
    return Actor(net, in_keys=[obs_key], spec=action_spec)


class Float32(nn.Module):
    """Casts its input to float32 (a no-op on float32): under ``optim.autocast=bfloat16`` the network's matrix
    products run in bfloat16, but the distribution it parametrizes samples and takes log-probabilities in
    float32 (SAC's entropy term in bfloat16 would be too coarse)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.float()


def make_tanh_normal_actor(obs_dim: int, action_spec: Bounded, *, obs_key="observation",
                           hidden: tuple[int, ...] = (256, 256),
                           encoder: TensorDictModule | None = None) -> ProbabilisticActor:
    """SAC's TanhNormal actor (RLPD: 2x256), returning ``action`` and its log-probability. With ``encoder``
    (e.g. :func:`make_pixel_encoder`, writing ``obs_key``) the actor reads the encoder's input instead."""
    net = nn.Sequential(_mlp(obs_dim, 2 * action_spec.shape[-1], hidden, False, 0.0), Float32(),
                        NormalParamExtractor())
    module = TensorDictModule(net, in_keys=[obs_key], out_keys=["loc", "scale"])
    if encoder is not None:
        module = TensorDictSequential(encoder, module)
    return ProbabilisticActor(
        module, in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True,
    )


class DrQEncoder(nn.Module):
    """IBRL's MetaWorld pixel encoder: 4 conv layers of 32 channels (strides 2, 1, 1, 1), flattened.

    Input ``uint8`` or float images ``[..., H, W, 3]`` (HWC, as the envs write them) are scaled to
    [-0.5, 0.5].
    """

    def __init__(self, image_size: int = 84, channels: int = 32) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, channels, 3, stride=2), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            self.out_dim = int(self.net(torch.zeros(1, 3, image_size, image_size)).shape[-1])

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        batch = pixels.shape[:-3]
        x = pixels.reshape(-1, *pixels.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0 - 0.5
        return self.net(x).reshape(*batch, self.out_dim)


class RandomShift(nn.Module):
    """DrQ's random-shift augmentation: replicate-pad by ``pad`` px and crop back at a random offset."""

    def __init__(self, pad: int = 4) -> None:
        super().__init__()
        self.pad = pad

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:  # [..., H, W, C]
        batch, (h, w, c) = pixels.shape[:-3], pixels.shape[-3:]
        x = pixels.reshape(-1, h, w, c).permute(0, 3, 1, 2).float()
        x = nn.functional.pad(x, (self.pad,) * 4, mode="replicate")
        n = x.shape[0]
        dx = torch.randint(0, 2 * self.pad + 1, (n,), device=x.device)
        dy = torch.randint(0, 2 * self.pad + 1, (n,), device=x.device)
        out = torch.stack([x[i, :, dy[i]:dy[i] + h, dx[i]:dx[i] + w] for i in range(n)])
        return out.permute(0, 2, 3, 1).reshape(*batch, h, w, c).to(pixels.dtype)


def make_pixel_encoder(image_size: int = 84, *, latent: int = 50, in_key="pixels",
                       out_key="embedding") -> TensorDictModule:
    """``pixels -> embedding``: :class:`DrQEncoder`, then a linear map to ``latent`` features with LayerNorm and
    tanh (DrQ/IBRL's trunk). Augmentation is not inside: shift the sampled batch in the update step
    (:class:`RandomShift`), so acting and evaluation see the true frames."""
    enc = DrQEncoder(image_size)
    return TensorDictModule(nn.Sequential(enc, nn.Linear(enc.out_dim, latent), nn.LayerNorm(latent), nn.Tanh()),
                            in_keys=[in_key], out_keys=[out_key])


def with_pixel_encoder(module: TensorDictModule, image_size: int = 84, *, latent: int = 50) -> TensorDictSequential:
    """``module`` (reading ``"embedding"``) behind its own pixel encoder, as one network whose input is
    ``"pixels"``. Each network (actor, Q-network, BC policy) gets its own encoder, trained by its own loss
    (IBRL shares the Q-network's encoder with the actor under stop-gradient; a TorchRL loss owns one parameter
    set per network, so here the actor's encoder is its own)."""
    return TensorDictSequential(make_pixel_encoder(image_size, latent=latent), module)
