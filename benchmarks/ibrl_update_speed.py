"""IBRL state updates/s: the project's ``IBRLLoss`` against the IBRL repository's own ``QAgent.update``, same process.

Usage:
    git --git-dir=/work/.mirror/hengyuan-hu+ibrl/repo archive HEAD | tar -x -C /tmp/ibrl   # any IBRL checkout
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ibrl_update_speed.py --ibrl-repo /tmp/ibrl [--updates 20] \
        [--rounds 3] [--batch 256]

One update, on both sides: the critic step (IBRL's bootstrap: the BC and the target actor's proposals, the higher
min-of-a-random-pair value wins), the actor step (-min over all heads of Q(s, π(s) + clipped noise)) and the soft
updates of both targets, each network with its own Adam (lr 1e-4). The shapes are the reference's MetaWorld state
agent (``QAgentConfig`` with ``use_state``): 39-d observations, 4-d actions, a 10-head critic of 3 x 512 layers
(no LayerNorm, ``MultiFcQConfig``), a 3 x 512 actor with dropout 0.5 (``FcActorConfig``), a frozen BC policy of the
actor's shape, batch 256, on random batches (the same ones for both). ``rounds`` alternate the two sides back to
back; the table gives each side's best round and the ratio to the reference. More rows: the recipes' 256-wide
agent (2 x 256 with LayerNorm, the project's default), and both agents as the loss was before 2026-12-22 (every
target head run; the actor loss's backward through a critic wrapped in fresh Parameters).

The reference is imported from ``--ibrl-repo`` (never copied here). Its ``common_utils`` package also loads a
compiled replay buffer and logging helpers (psutil, tabulate, wandb) that the update never calls; the benchmark
imports only the modules the update uses (``rl/``, ``networks/``, ``common_utils/py/{ibrl_utils,data_aug,
helper}.py``), with placeholders for those three packages that raise if anything touches them (and no
parameter-count table at construction).
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import io
import sys
import time
import types
from pathlib import Path
from types import SimpleNamespace

import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.objectives import SoftUpdate

from torchrl_d2r.objectives import IBRLLoss, make_deterministic_actor, make_ensemble_qvalue
from torchrl_d2r.objectives.update import optimize_step

OBS, ACT, GAMMA = 39, 4, 0.99


class _Absent(types.ModuleType):
    """A placeholder for a package the reference imports but its update never uses: any attribute raises."""

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)

        def unavailable(*args, **kwargs):
            raise RuntimeError(f"{self.__name__}.{name}: not installed here, and the IBRL update never calls it")

        return unavailable


def load_reference(repo: Path):
    """The reference's ``QAgent`` and configs, from an IBRL checkout."""
    if not (repo / "rl" / "q_agent.py").is_file():
        raise SystemExit(f"--ibrl-repo {repo}: no rl/q_agent.py there; point it at a checkout of hengyuan-hu/ibrl.")
    import torch._dynamo  # noqa: F401  (torch probes tabulate when dynamo loads: load it before the placeholders)

    sys.path.insert(0, str(repo))
    stubs = [name for name in ("psutil", "tabulate", "wandb") if importlib.util.find_spec(name) is None]
    for name in stubs:
        sys.modules[name] = _Absent(name)
    try:
        package = types.ModuleType("common_utils")  # the package without its __init__ (rela, loggers)
        package.__path__ = [str(repo / "common_utils")]
        sys.modules["common_utils"] = package
        helper = importlib.import_module("common_utils.py.helper")
        package.ibrl_utils = importlib.import_module("common_utils.py.ibrl_utils")
        package.RandomShiftsAug = importlib.import_module("common_utils.py.data_aug").RandomShiftsAug
        package.wrap_ruler = helper.wrap_ruler
        package.count_parameters = lambda module: None  # a construction-time table (tabulate), not the update
        package.MultiCounter = object  # only an annotation in QAgent
        q_agent = importlib.import_module("rl.q_agent")
    finally:
        for name in stubs:
            del sys.modules[name]
    return q_agent


class _ReferenceBC(torch.nn.Module):
    """A frozen BC policy with the reference's ``act`` interface (its actor's network, the mean action)."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net.eval().requires_grad_(False)

    def act(self, obs: dict, cpu: bool = False) -> torch.Tensor:
        return self.net(obs["state"])


def reference_agent(q_agent):
    cfg = q_agent.QAgentConfig(device="cpu", act_method="ibrl", lr=1e-4)
    with contextlib.redirect_stdout(io.StringIO()):  # it prints its networks
        agent = q_agent.QAgent(True, (OBS,), (ACT,), ACT, "", cfg)
    bc = q_agent.FcActor((OBS,), ACT, q_agent.FcActorConfig())
    agent.add_bc_policy(_ReferenceBC(torch.nn.Sequential(bc.net, torch.nn.Tanh())))
    return agent


def _as_before(loss: IBRLLoss) -> None:
    """The loss as it was before 2026-12-22: every target head run, and the actor loss's detached critic wrapped
    in fresh Parameters (tensordict's default), so its backward also computed the critic's weight gradients."""
    loss._head_param_keys = loss.num_qvalue_heads = None

    def wrapping_q(td, action, params):
        td = td.select(*loss.qvalue_network.in_keys, strict=False).set(loss.tensor_keys.action, action)
        with params.to_module(loss.qvalue_network, preserve_module_state=True):
            return loss.qvalue_network(td)[loss.tensor_keys.state_action_value]

    loss._q = wrapping_q


def project_update(hidden: tuple[int, ...], layer_norm: bool, dropout: float, before: bool = False):
    spec = Bounded(-torch.ones(ACT), torch.ones(ACT))
    actor = make_deterministic_actor(OBS, spec, hidden=hidden, layer_norm=layer_norm, dropout=dropout)
    bc = make_deterministic_actor(OBS, spec, hidden=hidden, layer_norm=layer_norm, dropout=dropout).eval()
    qnet = make_ensemble_qvalue(OBS, ACT, num_heads=10, hidden=hidden, layer_norm=layer_norm)
    loss = IBRLLoss(actor, qnet, bc, action_spec=spec, num_min_qvalue_nets=2)
    loss.make_value_estimator(gamma=GAMMA)
    if before:
        _as_before(loss)
    optims = [torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), lr=1e-4),
              torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=1e-4)]
    updater = SoftUpdate(loss, tau=0.01)
    return lambda batch: optimize_step(loss, batch, optims, updater)


def batches(n: int, size: int, seed: int = 0) -> list[dict]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        obs, nxt = torch.randn(size, OBS, generator=g), torch.randn(size, OBS, generator=g)
        out.append({"obs": obs, "next": nxt, "action": torch.rand(size, ACT, generator=g) * 2 - 1,
                    "reward": (torch.rand(size, generator=g) < 0.1).float()})
    return out


def as_tensordict(b: dict) -> TensorDict:
    n = b["obs"].shape[0]
    false = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict({"observation": b["obs"], "action": b["action"],
                       "next": {"observation": b["next"], "reward": b["reward"].unsqueeze(-1), "done": false,
                                "terminated": false}}, [n])


def as_reference_batch(b: dict) -> SimpleNamespace:
    return SimpleNamespace(obs={"state": b["obs"]}, next_obs={"state": b["next"]}, action={"action": b["action"]},
                           reward=b["reward"], bootstrap=torch.full_like(b["reward"], GAMMA))


def rate(step, data: list) -> float:
    step(data[0])  # warm-up (allocator, first-call dispatch)
    start = time.perf_counter()
    for batch in data:
        step(batch)
    return len(data) / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ibrl-repo", type=Path, required=True, help="a checkout of hengyuan-hu/ibrl")
    parser.add_argument("--updates", type=int, default=20, help="updates per side per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    q_agent = load_reference(args.ibrl_repo)
    agent = reference_agent(q_agent)
    data = batches(args.updates, args.batch)
    ref_data, td_data = [as_reference_batch(b) for b in data], [as_tensordict(b) for b in data]
    sides = {
        "IBRL repo QAgent.update (3 x 512, 10 heads)": (lambda b: agent.update(b, 0.1, True), ref_data),
        "IBRLLoss (3 x 512, 10 heads)": (project_update((512,) * 3, False, 0.5), td_data),
        "IBRLLoss before 2026-12-22 (3 x 512, 10 heads)": (project_update((512,) * 3, False, 0.5, True), td_data),
        "IBRLLoss, the recipes' width (2 x 256, LayerNorm)": (project_update((256,) * 2, True, 0.0), td_data),
        "the same, before 2026-12-22": (project_update((256,) * 2, True, 0.0, True), td_data),
    }
    best = {name: 0.0 for name in sides}
    for _ in range(args.rounds):
        for name, (step, d) in sides.items():
            best[name] = max(best[name], rate(step, d))
    reference = next(iter(best.values()))
    print(f"batch {args.batch}, {args.threads} thread(s), {args.updates} updates x {args.rounds} rounds (best round)")
    print(f"{'update':<56} {'updates/s':>10} {'ratio':>7}")
    for name, value in best.items():
        print(f"{name:<56} {value:>10.2f} {value / reference:>7.2f}")


if __name__ == "__main__":
    main()
