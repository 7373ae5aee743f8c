"""Q-ensemble updates/s: the single-module ``EnsembleQMLP`` (one ``baddbmm`` per layer for all heads) against
TorchRL's expanded-parameter ensemble (``tensordict.nn.EnsembleModule``: one MLP's parameters stacked along a
head dimension, run through ``torch.vmap``), on the CPU.

Usage:
    .venv/bin/python benchmarks/ensemble_speed.py [--updates 40] [--batch 256] [--threads 1] [--heads 10 2]

Both critics are the same function: per head an MLP ``[obs, act] -> 256 -> 256 -> 1`` with LayerNorm before each
ReLU (RLPD's and IBRL's critics), 39-d observations, 4-d actions. One update is what the losses do with the
critic per step: the target values at ``(s', a')`` without gradient, the predictions at ``(s, a)``, the
squared-error loss over all heads, backward, an Adam step, then the actor-side call (``Q(s, π(s))`` with the
gradient to the action only). Both run in the same process, interleaved, after a warm-up; the median of
``--repeats`` timed blocks is reported. torch.compile is not used.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from tensordict.nn import EnsembleModule, TensorDictModule
from torch import nn

from torchrl_d2r.objectives import EnsembleQMLP

OBS, ACT = 39, 4


class VmapEnsembleQ(nn.Module):
    """TorchRL's way: ``EnsembleModule`` over one LayerNorm MLP, writing ``[..., H]`` like EnsembleQMLP."""

    def __init__(self, obs_dim: int, action_dim: int, *, num_heads: int, hidden=(256, 256)) -> None:
        super().__init__()
        layers, d = [], obs_dim + action_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.LayerNorm(h), nn.ReLU()]
            d = h
        layers.append(nn.Linear(d, 1))
        base = TensorDictModule(nn.Sequential(*layers), in_keys=["obs_act"], out_keys=["q"])
        self.ensemble = EnsembleModule(base, num_copies=num_heads)  # re-initialises each copy

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([observation, action], -1)
        td = TensorDict(obs_act=x, batch_size=x.shape[:-1])
        return self.ensemble(td)["q"].squeeze(-1).movedim(0, -1)  # [H, ...] -> [..., H]


def _update(net: nn.Module, target: nn.Module, opt: torch.optim.Optimizer, batch: dict) -> None:
    with torch.no_grad():
        y = batch["r"] + 0.99 * target(batch["s2"], batch["a2"]).min(-1).values
    pred = net(batch["s"], batch["a"])
    loss = (pred - y.unsqueeze(-1)).pow(2).sum(-1).mean()
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    a = batch["a"].clone().requires_grad_(True)
    net.requires_grad_(False)
    (-net(batch["s"], a).min(-1).values.mean()).backward()
    net.requires_grad_(True)


def _rate(make, heads: int, batch_size: int, updates: int) -> float:
    torch.manual_seed(0)
    net, target = make(heads), make(heads)
    target.load_state_dict(net.state_dict())
    opt = torch.optim.Adam(net.parameters(), lr=3e-4)
    g = torch.Generator().manual_seed(0)
    batch = {"s": torch.randn(batch_size, OBS, generator=g), "a": torch.rand(batch_size, ACT, generator=g) * 2 - 1,
             "s2": torch.randn(batch_size, OBS, generator=g), "a2": torch.rand(batch_size, ACT, generator=g) * 2 - 1,
             "r": torch.rand(batch_size, generator=g)}
    for _ in range(3):
        _update(net, target, opt, batch)
    start = time.perf_counter()
    for _ in range(updates):
        _update(net, target, opt, batch)
    return updates / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--updates", type=int, default=40)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--heads", type=int, nargs="+", default=[10, 2])
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    impls = {
        "EnsembleQMLP (baddbmm)": lambda h: EnsembleQMLP(OBS, ACT, num_heads=h),
        "EnsembleModule (vmap)": lambda h: VmapEnsembleQ(OBS, ACT, num_heads=h),
    }
    # same function: EnsembleQMLP and the vmapped MLP give the same Q values for the same weights
    ref = EnsembleQMLP(OBS, ACT, num_heads=2, hidden=(8, 8))
    vm = VmapEnsembleQ(OBS, ACT, num_heads=2, hidden=(8, 8))
    params = vm.ensemble.params_td["module"]
    with torch.no_grad():
        for i, lin in enumerate((0, 3, 6)):
            src = ref.linears[i] if i < 2 else ref.out
            params[str(lin), "weight"].copy_(src.weight.transpose(1, 2))
            params[str(lin), "bias"].copy_(src.bias.squeeze(1))
        s, a = torch.randn(5, OBS), torch.randn(5, ACT)
        assert torch.allclose(ref(s, a), vm(s, a), atol=1e-5), "the two ensembles are not the same function"
    print(f"torch {torch.__version__}, threads {args.threads}, batch {args.batch}, 256x256 LayerNorm heads")
    print(f"{'heads':>5} | {'implementation':<24} | {'updates/s':>9} | ratio")
    for heads in args.heads:
        rates = {name: [] for name in impls}
        for _ in range(args.repeats):  # interleaved, so a load change hits both
            for name, make in impls.items():
                rates[name].append(_rate(make, heads, args.batch, args.updates))
        base = statistics.median(rates["EnsembleQMLP (baddbmm)"])
        for name, r in rates.items():
            med = statistics.median(r)
            print(f"{heads:>5} | {name:<24} | {med:9.1f} | {med / base:.2f}")


if __name__ == "__main__":
    main()
