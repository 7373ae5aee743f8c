"""Gradient updates/s of IBRLLoss, EnsembleTD3Loss and RLPDLoss (state and pixel inputs, CPU, batch 256).

Usage:
    .venv/bin/python benchmarks/loss_speed.py [--updates 30] [--batch 256] [--threads 1] [--wide 1024] \
        [--device cpu|cuda] [--state-only]

One update = loss forward, backward of all loss terms, an Adam step per network and a soft target update.
State: 39-d MetaWorld observations, 256x256 networks, 10 Q heads each (the recipes' defaults; IBRL and TD3 take
the min over a random pair in the target). TD3 is the IBRL repo's RLPD agent (recipes/rlpd/config_td3.yaml).
Pixel: 84 px HWC
uint8 frames through a DrQ encoder (4 conv layers of 32 channels) in front of each network, with random-shift
augmentation. ``--wide W`` adds state rows with W x W networks (the IBRL repo's MetaWorld agents are 1024 wide),
to price what the reference width would cost on this CPU. Ratios are to the IBRL state update (256 wide) in the
same run. torch.compile is not used.
"""
from __future__ import annotations

import argparse
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded
from torchrl.objectives import SoftUpdate

from torchrl_d2r.objectives import (DrQEncoder, EnsembleTD3Loss, IBRLLoss, RandomShift, RLPDLoss,
                                    make_deterministic_actor, make_ensemble_qvalue, make_tanh_normal_actor)

OBS, ACT = 39, 4
SPEC = Bounded(-torch.ones(ACT), torch.ones(ACT))


def _encoder(key: str = "pixels") -> TensorDictModule:
    enc = DrQEncoder(84)
    return TensorDictModule(nn.Sequential(RandomShift(4), enc, nn.Linear(enc.out_dim, 50), nn.LayerNorm(50),
                                          nn.Tanh()), in_keys=[key], out_keys=["embedding"])


def _nets(kind: str, pixels: bool, heads: int, width: int = 256):
    obs_key, dim = ("embedding", 50) if pixels else ("observation", OBS)
    hidden = (width, width)
    if kind != "rlpd":
        actor = make_deterministic_actor(dim, SPEC, obs_key=obs_key, hidden=hidden)
    else:
        actor = make_tanh_normal_actor(dim, SPEC, obs_key=obs_key, hidden=hidden)
    q = make_ensemble_qvalue(dim, ACT, obs_key=obs_key, num_heads=heads, hidden=hidden)
    bc = make_deterministic_actor(dim, SPEC, obs_key=obs_key, hidden=hidden)
    if pixels:
        actor = TensorDictSequential(_encoder(), actor) if kind != "rlpd" else _pixel_sac_actor()
        q = TensorDictSequential(_encoder(), q)
        bc = TensorDictSequential(_encoder(), bc)
    return actor, q, bc


def _pixel_sac_actor():
    from tensordict.nn import NormalParamExtractor
    from torchrl.modules import ProbabilisticActor, TanhNormal

    head = TensorDictModule(nn.Sequential(nn.Linear(50, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                                          nn.Linear(256, 2 * ACT), NormalParamExtractor()),
                            in_keys=["embedding"], out_keys=["loc", "scale"])
    return ProbabilisticActor(TensorDictSequential(_encoder(), head), in_keys=["loc", "scale"], spec=SPEC,
                              distribution_class=TanhNormal,
                              distribution_kwargs={"low": SPEC.space.low, "high": SPEC.space.high},
                              return_log_prob=True)


def _batch(n: int, pixels: bool) -> TensorDict:
    obs = {"pixels": torch.randint(0, 256, (n, 84, 84, 3), dtype=torch.uint8)} if pixels else \
        {"observation": torch.randn(n, OBS)}
    nxt = {k: v.clone() for k, v in obs.items()}
    return TensorDict({**obs, "action": torch.rand(n, ACT) * 2 - 1,
                       "next": {**nxt, "reward": torch.rand(n, 1), "done": torch.zeros(n, 1, dtype=torch.bool),
                                "terminated": torch.zeros(n, 1, dtype=torch.bool)}}, [n])


def updates_per_second(kind: str, pixels: bool, n_updates: int, batch: int, heads: int = 10,
                       width: int = 256, device: str = "cpu") -> float:
    torch.manual_seed(0)
    actor, q, bc = (net.to(device) for net in _nets(kind, pixels, heads=heads, width=width))
    spec = SPEC.to(device)
    if kind == "ibrl":
        loss = IBRLLoss(actor, q, bc, action_spec=spec, num_min_qvalue_nets=2)
        keys = ("loss_actor", "loss_qvalue")
        tau = 0.01
    elif kind == "td3":
        loss = EnsembleTD3Loss(actor, q, action_spec=spec, num_min_qvalue_nets=2)
        keys = ("loss_actor", "loss_qvalue")
        tau = 0.01
    else:
        loss = RLPDLoss(actor, q, action_spec=spec)
        keys = ("loss_actor", "loss_qvalue", "loss_alpha")
        tau = 0.005
    loss.make_value_estimator(gamma=0.99)
    loss.to(device)
    optim = torch.optim.Adam([p for p in loss.parameters() if p.requires_grad], lr=3e-4)
    updater = SoftUpdate(loss, tau=tau)
    data = _batch(batch, pixels).to(device)
    sync = torch.cuda.synchronize if torch.device(device).type == "cuda" else (lambda: None)

    def step():
        out = loss(data)
        optim.zero_grad()
        sum(out[k] for k in keys).backward()
        optim.step()
        updater.step()

    step()  # warm-up
    sync()
    start = time.perf_counter()
    for _ in range(n_updates):
        step()
    sync()
    return n_updates / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=30)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--wide", type=int, nargs="*", default=[], metavar="W",
                        help="also time the state losses with W x W networks")
    parser.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N")
    parser.add_argument("--state-only", action="store_true", help="skip the pixel rows")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"{'loss':<10} {'input':<7} {'width':>6} {'updates/s':>10} {'ratio':>7}   (device {args.device})")
    base = None
    inputs = (False,) if args.state_only else (False, True)
    rows = [(kind, pixels, 256) for kind in ("ibrl", "td3", "rlpd") for pixels in inputs]
    rows += [(kind, False, w) for w in args.wide for kind in ("ibrl", "td3", "rlpd")]
    for kind, pixels, width in rows:
        n = args.updates if not pixels else max(3, args.updates // 10)
        ups = updates_per_second(kind, pixels, n, args.batch, width=width, device=args.device)
        base = base or ups
        print(f"{kind:<10} {'pixels' if pixels else 'state':<7} {width:>6} {ups:10.2f} {ups / base:7.3f}",
              flush=True)


if __name__ == "__main__":
    main()
