"""IBRLLoss, EnsembleTD3Loss, RLPDLoss, the IBRL acting rule and the network factories, in TorchRL's loss-test style."""
from __future__ import annotations

import warnings

import pytest
import torch
from torch import nn
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SoftUpdate

from torchrl_d2r.objectives import (
    DrQEncoder,
    EnsembleQMLP,
    EnsembleTD3Loss,
    IBRLActor,
    IBRLLoss,
    RandomShift,
    RLPDLoss,
    make_deterministic_actor,
    make_ensemble_qvalue,
    make_tanh_normal_actor,
)

OBS, ACT, B, H = 6, 3, 16, 4
SPEC = Bounded(-torch.ones(ACT), torch.ones(ACT))


def _data(seed=0, reward_key="reward"):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        "observation": torch.randn(B, OBS, generator=g),
        "action": torch.rand(B, ACT, generator=g) * 2 - 1,
        "next": {"observation": torch.randn(B, OBS, generator=g), reward_key: torch.rand(B, 1, generator=g),
                 "done": torch.rand(B, 1, generator=g) > 0.7,
                 "terminated": torch.zeros(B, 1, dtype=torch.bool)},
    }, [B])


def _ibrl(**kwargs):
    torch.manual_seed(0)
    actor = make_deterministic_actor(OBS, SPEC, hidden=(32, 32))
    bc = make_deterministic_actor(OBS, SPEC, hidden=(32, 32))
    q = make_ensemble_qvalue(OBS, ACT, num_heads=H, hidden=(32, 32))
    return IBRLLoss(actor, q, bc, action_spec=SPEC, **kwargs).make_value_estimator(gamma=0.9)


def _td3(**kwargs):
    torch.manual_seed(0)
    actor = make_deterministic_actor(OBS, SPEC, hidden=(32, 32))
    q = make_ensemble_qvalue(OBS, ACT, num_heads=H, hidden=(32, 32))
    return EnsembleTD3Loss(actor, q, action_spec=SPEC, **kwargs).make_value_estimator(gamma=0.9)


def _rlpd(**kwargs):
    torch.manual_seed(0)
    actor = make_tanh_normal_actor(OBS, SPEC, hidden=(32, 32))
    q = make_ensemble_qvalue(OBS, ACT, num_heads=10, hidden=(32, 32))
    return RLPDLoss(actor, q, action_spec=SPEC, **kwargs).make_value_estimator(gamma=0.9)


def _grads(params):
    return [p.grad for p in params.values(True, True) if isinstance(p, torch.Tensor)]


def _zero(loss):
    for p in loss.parameters():
        p.grad = None


# ---- IBRL ------------------------------------------------------------------------------------

def test_ibrl_gradients_go_only_to_their_own_network():
    loss = _ibrl()
    out = loss(_data())
    out["loss_actor"].backward()
    assert all(g is not None and g.abs().sum() > 0 for g in _grads(loss.actor_network_params))
    assert all(g is None or g.abs().sum() == 0 for g in _grads(loss.qvalue_network_params))
    _zero(loss)
    loss(_data())["loss_qvalue"].backward()
    assert all(g is not None for g in _grads(loss.qvalue_network_params))
    assert all(g is None or g.abs().sum() == 0 for g in _grads(loss.actor_network_params))
    assert all(p.grad is None and not p.requires_grad for p in loss.bc_actor_network.parameters())


def _check_unchanged_but_priority(td, before, loss):
    """TorchRL's losses leave their input unchanged except the priority key, where they write the TD error."""
    key = loss.tensor_keys.priority
    assert set(td.keys(True)) == set(before.keys(True)) | {key}
    assert (td.exclude(key) == before).all()
    prio = td.get(key)
    assert prio.shape == td.shape and not prio.requires_grad and (prio >= 0).all()


def test_ibrl_leaves_the_input_unchanged_except_the_priority():
    loss = _ibrl()
    td = _data()
    before = td.clone()
    loss(td)
    _check_unchanged_but_priority(td, before, loss)


def test_ibrl_target_matches_a_direct_computation():
    """y = r + γ(1 - terminated)·max(min_h Q̄(s', π̄(s')), min_h Q̄(s', bc(s'))) with no target noise."""
    loss = _ibrl(policy_noise=0.0, actor_noise=False)
    td = _data()
    out = loss(td)
    nxt = td["next"].select("observation")
    with loss.target_actor_network_params.to_module(loss.actor_network):
        a_rl = loss.actor_network(nxt.clone())["action"]
    a_il = loss.bc_actor_network(nxt.clone())["action"]
    with loss.target_qvalue_network_params.to_module(loss.qvalue_network):
        q_rl = loss.qvalue_network(nxt.clone().set("action", a_rl))["state_action_value"].min(-1).values
        q_il = loss.qvalue_network(nxt.clone().set("action", a_il))["state_action_value"].min(-1).values
    r = td["next", "reward"].squeeze(-1)
    want = r + 0.9 * torch.maximum(q_rl, q_il)  # never terminated here; TD0 ignores done for bootstrapping
    assert torch.allclose(out["target_value"], want, atol=1e-6)
    assert out["bc_action_chosen"] == pytest.approx((q_il > q_rl).float().mean().item())
    with loss.qvalue_network_params.to_module(loss.qvalue_network):
        pred = loss.qvalue_network(td.select("observation", "action").clone())["state_action_value"]
    assert torch.allclose(out["loss_qvalue"], ((pred - want[:, None]) ** 2).sum(-1).mean(), atol=1e-6)
    with loss.actor_network_params.to_module(loss.actor_network):
        a = loss.actor_network(td.select("observation").clone())["action"]
    with loss.qvalue_network_params.to_module(loss.qvalue_network):
        qa = loss.qvalue_network(td.select("observation").clone().set("action", a))["state_action_value"]
    assert torch.allclose(out["loss_actor"], -qa.min(-1).values.mean(), atol=1e-6)


def test_ibrl_terminated_stops_bootstrapping():
    loss = _ibrl(policy_noise=0.0)
    td = _data()
    td["next", "terminated"] = torch.ones(B, 1, dtype=torch.bool)
    td["next", "done"] = torch.ones(B, 1, dtype=torch.bool)
    out = loss(td)
    assert torch.allclose(out["target_value"], td["next", "reward"].squeeze(-1))


def test_ibrl_set_keys_and_bad_key():
    loss = _ibrl()
    loss.set_keys(reward="vlm_reward")
    out = loss(_data(reward_key="vlm_reward"))
    assert torch.isfinite(out["loss_qvalue"])
    assert ("next", "vlm_reward") in loss.in_keys
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(rewards="x")
    with pytest.raises(TypeError):
        IBRLLoss(loss.actor_network, loss.qvalue_network, loss.bc_actor_network, action_spec=SPEC, gamma=0.9)
    with pytest.raises(ValueError, match="but not both or none"):
        IBRLLoss(loss.actor_network, loss.qvalue_network, loss.bc_actor_network)


def test_ibrl_random_subset_of_heads_for_the_target():
    loss = _ibrl(policy_noise=0.0, num_min_qvalue_nets=2)
    td = _data()
    targets = {tuple(loss(td)["target_value"].tolist()) for _ in range(8)}
    assert len(targets) > 1  # a different pair of heads per update


def test_soft_update_moves_the_targets():
    loss = _ibrl()
    updater = SoftUpdate(loss, tau=0.5)
    before = loss.target_qvalue_network_params.clone()
    for p in loss.qvalue_network_params.values(True, True):
        p.data.add_(1.0)
    updater.step()
    diff = (loss.target_qvalue_network_params - before).apply(lambda x: x.abs().max())
    assert all(float(v) == pytest.approx(0.5) for v in diff.values(True, True))


def test_ibrl_actor_takes_the_higher_valued_proposal():
    loss = _ibrl()
    policy = IBRLActor(loss)
    td = _data().select("observation")
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = policy(td.clone())
    with loss.actor_network_params.to_module(loss.actor_network):
        a_rl = loss.actor_network(td.clone())["action"]
    a_il = loss.bc_actor_network(td.clone())["action"]
    with loss.target_qvalue_network_params.to_module(loss.qvalue_network):
        q = torch.stack([loss.qvalue_network(td.clone().set("action", a))["state_action_value"].min(-1).values
                         for a in (a_rl, a_il)], -1)
    bc = out["ibrl_bc_chosen"].squeeze(-1)
    assert torch.equal(bc, q[:, 1] > q[:, 0])
    assert torch.allclose(out["action"], torch.where(bc[:, None], a_il, a_rl))
    # exploring: the RL proposal is noisy, the BC one is not
    with set_exploration_type(ExplorationType.RANDOM):
        noisy = policy(td.clone())
    rl_rows = ~noisy["ibrl_bc_chosen"].squeeze(-1)
    assert not torch.allclose(noisy["action"][rl_rows], a_rl[rl_rows])
    soft = IBRLActor(loss, mode="ibrl_soft", beta=0.0)
    frac = torch.stack([soft(td.clone())["ibrl_bc_chosen"].float().mean() for _ in range(50)]).mean()
    assert 0.3 < frac < 0.7  # β = 0: a coin flip
    with pytest.raises(ValueError, match="mode must be"):
        IBRLActor(loss, mode="greedy")
    # the online Q-network instead of the target; "critic" was its old name (it names the VLM reward model)
    online = IBRLActor(loss, use_target_qvalue=False)
    with loss.qvalue_network_params.to_module(loss.qvalue_network):
        q_online = torch.stack([loss.qvalue_network(td.clone().set("action", a))["state_action_value"].min(-1).values
                                for a in (a_rl, a_il)], -1)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(online(td.clone())["ibrl_bc_chosen"].squeeze(-1), q_online[:, 1] > q_online[:, 0])
    with pytest.warns(DeprecationWarning, match="use_target_qvalue"):
        assert IBRLActor(loss, use_target_critic=False).use_target_qvalue is False


def test_ibrl_actor_in_a_collector():
    from torchrl.collectors import Collector

    from torchrl_d2r.envs import make_env

    env = make_env("metaworld/coffee-push", max_steps=5, seed=0)
    torch.manual_seed(0)
    obs_dim = env.observation_spec["observation"].shape[-1]
    spec = env.action_spec
    loss = IBRLLoss(make_deterministic_actor(obs_dim, spec, hidden=(16,)),
                    make_ensemble_qvalue(obs_dim, 4, hidden=(16,)),
                    make_deterministic_actor(obs_dim, spec, hidden=(16,)), action_spec=spec)
    # IBRLActor keeps no recurrent state: opt out of torchrl 0.14's InitTracker auto-registration, as the recipes do
    collector = Collector(env, IBRLActor(loss), frames_per_batch=5, total_frames=10,
                          auto_register_policy_transforms=False)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and "ibrl_bc_chosen" in batches[0].keys()
    assert spec.is_in(batches[0]["action"])


# ---- ensemble TD3 (the IBRL repo's RLPD agent) -----------------------------------------------

def test_td3_gradients_go_only_to_their_own_network_and_input_unchanged_but_the_priority():
    loss = _td3(num_min_qvalue_nets=2)
    td = _data()
    before = td.clone()
    loss(td)["loss_actor"].backward()
    assert all(g is not None and g.abs().sum() > 0 for g in _grads(loss.actor_network_params))
    assert all(g is None or g.abs().sum() == 0 for g in _grads(loss.qvalue_network_params))
    _zero(loss)
    loss(td)["loss_qvalue"].backward()
    assert all(g is not None for g in _grads(loss.qvalue_network_params))
    assert all(g is None or g.abs().sum() == 0 for g in _grads(loss.actor_network_params))
    _check_unchanged_but_priority(td, before, loss)
    assert "bc_action_chosen" not in loss(td).keys()


def test_td3_target_matches_a_direct_computation():
    """y = r + γ·min over the chosen heads of Q̄(s', π̄(s')), with the smoothing noise switched off."""
    loss = _td3(policy_noise=0.0, actor_noise=False, num_min_qvalue_nets=2)
    td = _data()
    out = loss(td)
    nxt = td["next"].select("observation")
    with loss.target_actor_network_params.to_module(loss.actor_network):
        a = loss.actor_network(nxt.clone())["action"]
    with loss.target_qvalue_network_params.to_module(loss.qvalue_network):
        q = loss.qvalue_network(nxt.clone().set("action", a))["state_action_value"]
    r = td["next", "reward"].squeeze(-1)
    pairs = [(i, j) for i in range(H) for j in range(i + 1, H)]
    matches = [p for p in pairs if torch.allclose(out["target_value"], r + 0.9 * q[:, p].min(-1).values, atol=1e-6)]
    assert matches, "the target is the min over no pair of target heads"
    assert not torch.allclose(out["target_value"], r + 0.9 * q.min(-1).values)  # a pair, not all heads
    want = r + 0.9 * q[:, matches[0]].min(-1).values
    with loss.qvalue_network_params.to_module(loss.qvalue_network):
        pred = loss.qvalue_network(td.select("observation", "action").clone())["state_action_value"]
    assert torch.allclose(out["loss_qvalue"], ((pred - want[:, None]) ** 2).sum(-1).mean(), atol=1e-6)


# ---- RLPD ------------------------------------------------------------------------------------

def test_rlpd_gradients_go_only_to_their_own_network():
    loss = _rlpd()
    out = loss(_data())
    out["loss_actor"].backward()
    assert all(g is not None for g in _grads(loss.actor_network_params))
    assert all(g is None or g.abs().sum() == 0 for g in _grads(loss.qvalue_network_params))
    assert loss.log_alpha.grad is None
    _zero(loss)
    out = loss(_data())
    out["loss_qvalue"].backward()
    assert all(g is not None for g in _grads(loss.qvalue_network_params))
    assert all(g is None or g.abs().sum() == 0 for g in _grads(loss.actor_network_params))
    _zero(loss)
    loss(_data())["loss_alpha"].backward()
    assert loss.log_alpha.grad is not None
    assert all(g is None or g.abs().sum() == 0 for g in _grads(loss.actor_network_params))


def test_rlpd_leaves_the_input_unchanged_except_the_priority():
    loss = _rlpd()
    td = _data()
    before = td.clone()
    loss(td)
    _check_unchanged_but_priority(td, before, loss)


# ---- what the three losses share: priority, value estimators, constructors --------------------

_LOSSES = {"ibrl": _ibrl, "td3": _td3, "rlpd": _rlpd}


class _PyTree:
    """A sum/min "segment tree" in plain torch: the API PrioritizedSampler uses. The pinned stack's torchrl
    C++ extension does not load against torch 2.11 (undefined symbol), so torchrl's own trees are None here."""

    def __init__(self, capacity, reduce):
        self.values, self.reduce = torch.zeros(capacity, dtype=torch.float64), reduce

    def __getitem__(self, index):
        return self.values[torch.as_tensor(index)]

    def __setitem__(self, index, value):
        self.values[torch.as_tensor(index)] = torch.as_tensor(value, dtype=torch.float64)

    def query(self, start, end):
        v = self.values[start:end]
        return float(v.sum() if self.reduce == "sum" else v.min())

    def scan_lower_bound(self, mass):
        return torch.searchsorted(self.values.cumsum(0), torch.as_tensor(mass, dtype=torch.float64)).numpy()


def _prioritized_rb(priority_key):
    from torchrl.data import LazyTensorStorage, PrioritizedSampler, TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import SumSegmentTreeFp32

    class Sampler(PrioritizedSampler):
        def _init(self):
            if SumSegmentTreeFp32 is not None:  # torchrl's extension works: use its trees
                return super()._init()
            self._sum_tree, self._min_tree = _PyTree(self._max_capacity, "sum"), _PyTree(self._max_capacity, "min")
            self._max_priority = None

    return TensorDictReplayBuffer(storage=LazyTensorStorage(64), sampler=Sampler(64, alpha=0.7, beta=0.5),
                                  batch_size=B, priority_key=priority_key)


@pytest.mark.parametrize("name", list(_LOSSES))
def test_priority_is_the_td_error_and_feeds_a_prioritized_buffer(name):
    loss = _LOSSES[name]()
    rb = _prioritized_rb(loss.tensor_keys.priority)
    rb.extend(_data())
    batch = rb.sample()
    out = loss(batch)
    prio = batch.get(loss.tensor_keys.priority)
    # the max over heads of the squared TD error of each transition (TorchRL's TD3Loss/REDQLoss reduction)
    want = (out["pred_value"] - out["target_value"].unsqueeze(-1)).pow(2).max(-1).values
    assert prio.shape == batch.shape and torch.allclose(prio, want)
    rb.update_tensordict_priority(batch)
    sampler = rb._sampler
    index = batch["index"]
    stored = torch.as_tensor(sampler._sum_tree[index], dtype=torch.float32)
    expected = (prio + sampler._eps).pow(sampler._alpha)
    # an index sampled twice keeps one of its two priorities
    same = index[:, None] == index[None, :]
    assert (((stored[:, None] - expected[None, :]).abs() < 1e-4 * expected.max()) & same).any(-1).all()
    loss.set_keys(priority="my_priority")
    loss(batch)
    assert "my_priority" in batch.keys()


def _has_torchrl_trees() -> bool:
    from torchrl.data.replay_buffers.samplers import SumSegmentTreeFp32

    return SumSegmentTreeFp32 is not None


@pytest.mark.skipif(not _has_torchrl_trees(), reason="torchrl's C++ extension does not load against this torch build")
def test_priority_with_torchrls_own_prioritized_buffer():
    from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer

    loss = _td3()
    rb = TensorDictPrioritizedReplayBuffer(alpha=0.7, beta=0.5, storage=LazyTensorStorage(64), batch_size=B)
    rb.extend(_data())
    batch = rb.sample()
    loss(batch)
    rb.update_tensordict_priority(batch)
    assert torch.isfinite(rb.sample()["priority_weight"]).all()


@pytest.mark.parametrize("name", list(_LOSSES))
def test_trajectory_value_estimators_are_refused_with_the_reason(name):
    from torchrl.objectives import ValueEstimators

    loss = _LOSSES[name]()
    for vt in (ValueEstimators.TD1, ValueEstimators.TDLambda):
        with pytest.raises(ValueError, match="no trajectory"):
            loss.make_value_estimator(vt, gamma=0.9)
    with pytest.raises(NotImplementedError, match="TD0"):
        loss.make_value_estimator(ValueEstimators.GAE, gamma=0.9)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.5)
    assert loss.value_estimator.gamma == 0.5


@pytest.mark.parametrize("name", list(_LOSSES))
def test_shared_constructor(name):
    loss = _LOSSES[name]()
    assert torch.equal(loss.min_action, -torch.ones(ACT)) and torch.equal(loss.max_action, torch.ones(ACT))
    assert loss.reduction == "mean" and loss.loss_function == "l2"
    assert loss.target_qvalue_network_params is not None
    none = _LOSSES[name](reduction="none")
    out = none(_data())
    assert out["loss_qvalue"].shape == (B,) and out["loss_actor"].shape == (B,)


@pytest.mark.parametrize("backup_entropy", [True, False])
def test_rlpd_target_matches_a_direct_computation(backup_entropy):
    """y = r + γ·(min over a random pair of target heads of Q̄(s', a') - [α log π(a'|s')]), a' ~ π(s')."""
    loss = _rlpd(backup_entropy=backup_entropy, alpha_init=0.5)
    td = _data()
    torch.manual_seed(123)
    _, meta = loss.value_loss(td)
    torch.manual_seed(123)
    nxt = td["next"].select("observation").clone()
    with loss.actor_network_params.to_module(loss.actor_network):
        dist = loss.actor_network.get_dist(nxt)
    a = dist.rsample()
    logp = dist.log_prob(a)
    idx = torch.randperm(10)[:2]
    with loss.target_qvalue_network_params.to_module(loss.qvalue_network):
        q = loss.qvalue_network(nxt.clone().set("action", a))["state_action_value"]
    v = q[:, idx].min(-1).values - (0.5 * logp if backup_entropy else 0)
    want = td["next", "reward"].squeeze(-1) + 0.9 * v
    assert torch.allclose(meta["target_value"], want, atol=1e-5)


def test_rlpd_actor_uses_the_mean_over_heads_and_entropy_target():
    loss = _rlpd(alpha_init=0.2)
    assert loss.target_entropy == -ACT / 2
    td = _data()
    torch.manual_seed(5)
    loss_actor, meta = loss.actor_loss(td)
    torch.manual_seed(5)
    with loss.actor_network_params.to_module(loss.actor_network):
        dist = loss.actor_network.get_dist(td.select("observation").clone())
    a = dist.rsample()
    with loss.qvalue_network_params.to_module(loss.qvalue_network):
        q = loss.qvalue_network(td.select("observation").clone().set("action", a))["state_action_value"]
    assert torch.allclose(loss_actor, (0.2 * dist.log_prob(a) - q.mean(-1)).mean(), atol=1e-5)
    fixed = _rlpd(fixed_alpha=True)
    assert fixed(td)["loss_alpha"] == 0 and not any(p is fixed.log_alpha for p in fixed.parameters())


def test_rlpd_set_keys():
    loss = _rlpd()
    loss.set_keys(reward="vlm_reward")
    assert torch.isfinite(loss(_data(reward_key="vlm_reward"))["loss_qvalue"])


# ---- networks --------------------------------------------------------------------------------

def test_ensemble_heads_are_independent_and_layer_normed():
    net = EnsembleQMLP(OBS, ACT, num_heads=5, hidden=(16, 16))
    obs, act = torch.randn(7, OBS), torch.randn(7, ACT)
    q = net(obs, act)
    assert q.shape == (7, 5)
    q[:, 2].sum().backward()
    w = net.linears[0].weight.grad
    assert w[2].abs().sum() > 0 and w[[0, 1, 3, 4]].abs().sum() == 0
    assert any(isinstance(m, torch.nn.LayerNorm) for m in net.modules())
    assert net(obs.unsqueeze(0), act.unsqueeze(0)).shape == (1, 7, 5)


def test_drq_encoder_and_random_shift():
    enc = DrQEncoder(84)
    pixels = torch.randint(0, 256, (2, 5, 84, 84, 3), dtype=torch.uint8)
    assert enc(pixels).shape == (2, 5, enc.out_dim) and enc.out_dim == 32 * 35 * 35
    shift = RandomShift(4)
    out = shift(pixels)
    assert out.shape == pixels.shape and out.dtype == torch.uint8
    torch.manual_seed(0)
    img = torch.arange(84 * 84 * 3, dtype=torch.float32).reshape(1, 84, 84, 3)
    moved = shift(img)
    # a shift of the padded image: the centre of a shifted image is a translated copy of the original
    found = [(dy, dx) for dy in range(-4, 5) for dx in range(-4, 5)
             if torch.equal(moved[0, 10:70, 10:70], img[0, 10 + dy:70 + dy, 10 + dx:70 + dx])]
    assert len(found) == 1


# ---- the faithful MetaWorld RLPD pieces and RLPD+BC -----------------------------------------

def test_straight_through_clamp_passes_the_gradient_past_the_bounds():
    from torchrl_d2r.objectives.td3 import straight_through_clamp

    x = torch.tensor([-2.0, -0.5, 0.5, 3.0], requires_grad=True)
    y = straight_through_clamp(x, torch.tensor(-1.0), torch.tensor(1.0))
    assert torch.equal(y.detach(), torch.tensor([-1.0, -0.5, 0.5, 1.0]))
    (y * torch.tensor([1.0, 2.0, 3.0, 4.0])).sum().backward()
    assert torch.equal(x.grad, torch.tensor([1.0, 2.0, 3.0, 4.0]))  # a hard clamp gives 0 at -2 and 3
    h = torch.tensor([-2.0, 3.0], requires_grad=True)
    h.clamp(-1.0, 1.0).sum().backward()
    assert torch.equal(h.grad, torch.zeros(2))


@pytest.mark.parametrize("clamp, reaches", [("straight_through", True), ("hard", False)])
def test_td3_actor_loss_gradient_at_actions_past_the_bound(clamp, reaches):
    """The noisy action pushed past ±1 still passes ∇Q to the actor with the straight-through clamp, not with
    a hard one."""
    loss = _td3(actor_clamp=clamp)
    loss._noise = lambda like: torch.full_like(like, 0.9)  # a deterministic push: past +1 wherever a > 0.1
    captured = []
    act = loss._act

    def spy(td, params):
        a = act(td, params)
        if not captured:  # the first call is the actor loss's, with the trained parameters
            a.retain_grad()
            captured.append(a)
        return a

    loss._act = spy
    loss(_data())["loss_actor"].backward()
    (a,) = captured
    past = a.detach() + 0.9 > 1
    assert past.any() and (~past).any(), "the test needs actions on both sides of the bound"
    if reaches:
        assert (a.grad[past] != 0).all()
    else:
        assert (a.grad[past] == 0).all() and (a.grad[~past] != 0).any()


def test_td3_bc_term_reads_only_demo_rows():
    loss = _td3(num_min_qvalue_nets=2, bc_coef=0.5)
    td = _data()
    td["is_demo"] = torch.zeros(B, 1, dtype=torch.bool)
    td["is_demo"][:4] = True
    out = loss(td)
    a = loss._act(td, loss.actor_network_params).detach()
    want = 0.5 * (a[:4] - td["action"][:4]).pow(2).sum(-1).mean()
    assert torch.allclose(out["loss_actor_bc"], want, atol=1e-6)
    # changing an online row's action does not change the term; changing a demo row's does
    td2 = td.clone()
    td2["action"][10] = -td2["action"][10]
    assert torch.allclose(loss(td2)["loss_actor_bc"], want, atol=1e-6)
    td2["action"][0] = -td2["action"][0]
    assert not torch.allclose(loss(td2)["loss_actor_bc"], want, atol=1e-6)
    # the term trains the actor only
    _zero(loss)
    loss(td)["loss_actor_bc"].backward()
    assert all(g is not None and g.abs().sum() > 0 for g in _grads(loss.actor_network_params))
    assert all(g is None or g.abs().sum() == 0 for g in _grads(loss.qvalue_network_params))
    assert "is_demo" in loss.in_keys
    # no demo row in the batch: 0, not NaN
    td["is_demo"][:] = False
    assert loss(td)["loss_actor_bc"].item() == 0.0


def test_td3_bc_term_without_the_demo_flag_says_how_to_fix_it():
    loss = _td3(bc_coef=0.1)
    with pytest.raises(KeyError, match="is_demo"):
        loss(_data())
    with pytest.raises(ValueError, match="bc_coef"):
        _td3(bc_coef=-1.0)
    with pytest.raises(ValueError, match="actor_clamp"):
        _td3(actor_clamp="soft")
    plain = _td3()
    assert "loss_actor_bc" not in plain(_data()).keys() and "is_demo" not in plain.in_keys


def test_orthogonal_init_starts_every_head_unbiased():
    torch.manual_seed(0)
    q = EnsembleQMLP(OBS, ACT, num_heads=2, hidden=(64, 64), init="orthogonal")
    assert all(torch.count_nonzero(lin.bias) == 0 for lin in [*q.linears, q.out])
    w = q.linears[1].weight[0]  # [in, out], square here: orthogonal
    assert torch.allclose(w.T @ w, torch.eye(64), atol=1e-5)
    actor = make_deterministic_actor(OBS, SPEC, hidden=(32, 32), init="orthogonal")
    linears = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)]
    assert linears and all(torch.count_nonzero(m.bias) == 0 for m in linears)
    with pytest.raises(ValueError, match="init="):
        EnsembleQMLP(OBS, ACT, init="xavier")


@pytest.mark.parametrize("name", list(_LOSSES))
def test_estimator_instances_and_classes_are_taken_as_torchrl_losses_take_them(name):
    """make_value_estimator takes a TD0Estimator instance (used as given) or class, as LossModule does; the
    trajectory estimators are refused in every form; the loss value is the enum's with the same gamma."""
    from torchrl.objectives.value import TD0Estimator, TD1Estimator

    batch = _data()
    want = _LOSSES[name]().make_value_estimator(gamma=0.7)
    torch.manual_seed(0)
    expected = want(batch.clone())["loss_qvalue"]
    est = TD0Estimator(gamma=0.7, value_network=None)
    loss = _LOSSES[name]()
    loss.load_state_dict(want.state_dict())
    assert loss.make_value_estimator(est) is loss and loss.value_estimator is est
    torch.manual_seed(0)
    assert torch.allclose(loss(batch.clone())["loss_qvalue"], expected)
    assert loss.make_value_estimator(TD0Estimator, gamma=0.3).value_estimator.gamma == 0.3
    with pytest.raises(ValueError, match="no trajectory"):
        loss.make_value_estimator(TD1Estimator(gamma=0.9, value_network=None))
    with pytest.raises(ValueError, match="no trajectory"):
        loss.make_value_estimator(TD1Estimator, gamma=0.9)


@pytest.mark.parametrize("name", list(_LOSSES))
def test_priority_weights_give_torchrls_weighted_mean(name):
    """With priority_weight in the batch the loss is TorchRL's Σ l·w / Σ w (not mean(l·w)); without weights, or
    with use_prioritized_weights=False, it is the plain mean."""
    loss = _LOSSES[name]()
    loss.reduction = "none"
    batch = _data()
    torch.manual_seed(0)
    per_sample = loss(batch.clone())["loss_qvalue"]
    loss.reduction = "mean"
    w = torch.rand(B, 1, generator=torch.Generator().manual_seed(1)) * 3
    torch.manual_seed(0)
    weighted = loss(batch.clone().set("priority_weight", w))["loss_qvalue"]
    assert torch.allclose(weighted, (per_sample * w.squeeze(-1)).sum() / w.sum())
    loss.use_prioritized_weights = False
    torch.manual_seed(0)
    assert torch.allclose(loss(batch.clone().set("priority_weight", w))["loss_qvalue"], per_sample.mean())


def test_td3_actor_q_norm_makes_the_q_term_scale_free():
    """TD3+BC's normalisation: with ``actor_q_norm`` α the actor's Q term is -α·Q/mean|Q|, so a critic whose
    values are 10x larger (a reward paid at every step) leaves the actor loss and its gradient unchanged; the
    plain term grows 10x."""
    td = _data()

    def actor_loss_and_grad(scale, **kwargs):
        loss = _td3(**kwargs)
        loss._noise = torch.zeros_like  # deterministic: the same actor action in every call
        with torch.no_grad():
            loss.qvalue_network_params["module", "out", "weight"].mul_(scale)
            loss.qvalue_network_params["module", "out", "bias"].mul_(scale)
        _zero(loss)
        value = loss(td)["loss_actor"]
        value.backward()
        return value.detach(), torch.cat([g.flatten() for g in _grads(loss.actor_network_params)])

    plain, plain_grad = actor_loss_and_grad(1.0)
    plain10, plain10_grad = actor_loss_and_grad(10.0)
    assert torch.allclose(plain10, 10 * plain, rtol=1e-5) and torch.allclose(plain10_grad, 10 * plain_grad, rtol=1e-4)
    normed, normed_grad = actor_loss_and_grad(1.0, actor_q_norm=2.5)
    normed10, normed10_grad = actor_loss_and_grad(10.0, actor_q_norm=2.5)
    assert torch.allclose(normed10, normed, rtol=1e-5) and torch.allclose(normed10_grad, normed_grad, rtol=1e-4)
    # the scale is α / mean|Q| of the batch's min-over-heads values, detached (the direction is the plain one's)
    loss = _td3()
    q = loss._q(td, loss._act(td, loss.actor_network_params), loss.qvalue_network_params).min(-1).values
    assert torch.allclose(normed, plain * 2.5 / q.abs().mean(), rtol=1e-5)
    assert torch.allclose(normed_grad, plain_grad * 2.5 / q.abs().mean(), rtol=1e-4)
    with pytest.raises(ValueError, match="actor_q_norm"):
        _td3(actor_q_norm=0.0)


@pytest.mark.parametrize("make", [_td3, _ibrl, _rlpd], ids=["td3", "ibrl", "rlpd"])
def test_targets_run_only_the_random_subset_of_heads_with_the_same_values(make):
    """A target that takes the min over a random pair of heads runs those heads only (EnsembleQMLP's per-head
    slices), and gives what running every head and then picking the pair gave: the same loss values, TD errors
    and gradients for the same seed (the pair is drawn at the same point of the random stream)."""
    kwargs = {"num_min_qvalue_nets": 2}
    fast, slow = make(**kwargs), make(**kwargs)
    assert fast.num_qvalue_heads == (10 if make is _rlpd else H)
    assert len(fast._head_param_keys) == 2 * 3  # two hidden layers and the output, weight and bias each
    slow._head_param_keys = slow.num_qvalue_heads = None  # the all-heads path, as any other critic takes
    calls = []
    forward = type(fast.qvalue_network.module).forward

    def counting(module, observation, action):
        out = forward(module, observation, action)
        calls.append(out.shape[-1])
        return out

    type(fast.qvalue_network.module).forward = counting
    try:
        for seed in range(3):
            td_fast, td_slow = _data(seed), _data(seed)
            torch.manual_seed(seed)
            out_fast = fast(td_fast)
            torch.manual_seed(seed)
            out_slow = slow(td_slow)
            for key in out_fast.keys():
                assert torch.equal(out_fast[key], out_slow[key]), key
            assert torch.equal(td_fast["td_error"], td_slow["td_error"])
            _zero(fast), _zero(slow)
            sum(v for k, v in out_fast.items() if k.startswith("loss_")).backward()
            sum(v for k, v in out_slow.items() if k.startswith("loss_")).backward()
            for g_fast, g_slow in zip(_grads(fast.qvalue_network_params), _grads(slow.qvalue_network_params)):
                assert (g_fast is None and g_slow is None) or torch.equal(g_fast, g_slow)
    finally:
        type(fast.qvalue_network.module).forward = forward
    assert 2 in calls  # the targets ran two heads


def test_head_subsets_stay_off_for_critics_that_are_not_an_ensemble_mlp():
    """A critic whose ensemble layers live outside an EnsembleQMLP keeps the all-heads path."""
    from torchrl_d2r.objectives.common import _ensemble_head_params
    from torchrl_d2r.objectives.networks import EnsembleLinear

    assert _ensemble_head_params(nn.Sequential(nn.Linear(3, 3))) == (None, None)
    assert _ensemble_head_params(nn.Sequential(EnsembleLinear(4, 3, 1))) == (None, None)
    keys, heads = _ensemble_head_params(make_ensemble_qvalue(OBS, ACT, num_heads=5, hidden=(8,)))
    assert heads == 5 and keys == [("module", "linears", "0", "weight"), ("module", "linears", "0", "bias"),
                                   ("module", "out", "weight"), ("module", "out", "bias")]


def _leaves(grad_fn) -> list[torch.Tensor]:
    """The leaf tensors an autograd graph accumulates gradients into."""
    seen, stack, leaves = set(), [grad_fn], []
    while stack:
        node = stack.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        if hasattr(node, "variable"):
            leaves.append(node.variable)
        stack.extend(next_fn for next_fn, _ in node.next_functions)
    return leaves


@pytest.mark.parametrize("make", [_td3, _ibrl, _rlpd], ids=["td3", "ibrl", "rlpd"])
def test_actor_loss_graph_holds_no_critic_weight_and_its_gradients_are_unchanged(make):
    """The actor loss's frozen critic enters as plain tensors: its backward accumulates into the actor's parameters
    only (tensordict's default would wrap each detached critic tensor in a fresh Parameter and compute a weight
    gradient for it), and the actor's gradients are those of the Parameter-wrapping path."""
    loss = make()
    torch.manual_seed(0)
    out = loss(_data())
    actor_ids = {id(p) for p in loss.actor_network_params.values(True, True)}
    leaves = _leaves(out["loss_actor"].grad_fn)
    assert leaves and {id(v) for v in leaves} <= actor_ids
    _zero(loss)
    out["loss_actor"].backward()
    new = [g.clone() for g in _grads(loss.actor_network_params)]

    def wrapping_q(td, action, params):  # the call as it was: detached tensors wrapped in Parameters
        td = td.select(*loss.qvalue_network.in_keys, strict=False).set("action", action)
        with params.to_module(loss.qvalue_network, preserve_module_state=True):
            return loss.qvalue_network(td)["state_action_value"]

    loss._q = wrapping_q
    torch.manual_seed(0)
    old_out = loss(_data())
    assert len(_leaves(old_out["loss_actor"].grad_fn)) > len(leaves)  # the critic's wrapped weights were leaves
    _zero(loss)
    old_out["loss_actor"].backward()
    assert torch.equal(old_out["loss_actor"], out["loss_actor"])
    for g_new, g_old in zip(new, _grads(loss.actor_network_params)):
        assert torch.equal(g_new, g_old)


# ---- TorchRL's standard loss checks (test_cost.py's battery) ---------------------------------------------------

@pytest.mark.parametrize("make", [_td3, _ibrl, _rlpd], ids=["td3", "ibrl", "rlpd"])
def test_reset_parameters_recursive_redraws_every_trained_network(make):
    """``LossModule.reset_parameters_recursive`` (TorchRL's) re-initializes the actor and the critic in place, so
    the losses change; the frozen BC policy of IBRL has no functional parameters and keeps its weights."""
    loss = make()
    before = {k: v.detach().clone() for k, v in loss.named_parameters()}
    bc = [p.detach().clone() for p in loss.bc_actor_network.parameters()] if make is _ibrl else []
    torch.manual_seed(0)
    out = loss(_data())
    torch.manual_seed(123)
    loss.reset_parameters_recursive()
    after = dict(loss.named_parameters())
    changed = [k for k in before if not torch.equal(before[k], after[k].detach())]
    assert any("actor_network_params" in k for k in changed) and any("qvalue_network_params" in k for k in changed)
    torch.manual_seed(0)
    assert not torch.equal(loss(_data())["loss_qvalue"], out["loss_qvalue"])
    if bc:
        assert all(torch.equal(a, b) for a, b in zip(bc, loss.bc_actor_network.parameters()))


@pytest.mark.parametrize("make", [_td3, _ibrl, _rlpd], ids=["td3", "ibrl", "rlpd"])
def test_state_dict_round_trip_and_dtype_move(make):
    """A fresh loss that loads another's ``state_dict`` gives its outputs for the same seed and batch; ``.double()``
    moves every parameter, target and buffer (TorchRL's device/dtype move), and the loss still runs."""
    a, b = make(), make()
    with torch.no_grad():
        for p in b.parameters():
            p.add_(0.5)
    b.load_state_dict(a.state_dict())
    torch.manual_seed(0)
    out_a = a(_data())
    torch.manual_seed(0)
    out_b = b(_data())
    for key in out_a.keys():
        assert torch.equal(out_a[key], out_b[key]), key
    moved = make().double()  # moved before its first call, as TorchRL's tests and the recipes move a loss
    assert all(t.dtype == torch.float64 for t in [*moved.parameters(), *moved.buffers()] if t.is_floating_point())
    out = moved(_data().apply(lambda t: t.double() if t.is_floating_point() else t))
    assert out["loss_qvalue"].dtype == torch.float64 and torch.isfinite(out["loss_qvalue"])


@pytest.mark.parametrize("make", [_td3, _ibrl, _rlpd], ids=["td3", "ibrl", "rlpd"])
def test_every_key_renamed_with_set_keys_gives_the_same_losses(make):
    """``set_keys`` on the data keys that are not the networks' own (reward, done, terminated; TorchRL's
    ``test_*_tensordict_keys``): a batch with all of them renamed gives the same losses as the original batch with
    the default keys. (The action key is also the networks' in/out key: renaming it means building them with it.)"""
    plain, renamed = make(), make()
    names = {"reward": "rew", "done": "fin", "terminated": "term"}
    renamed.set_keys(**names)
    td = _data()
    other = td.clone()
    for key in ("reward", "done", "terminated"):
        other.rename_key_(("next", key), ("next", names[key]))
    torch.manual_seed(0)
    want = plain(td)
    torch.manual_seed(0)
    got = renamed(other)
    for key in ("loss_actor", "loss_qvalue"):
        assert torch.equal(want[key], got[key]), key
    assert ("next", "rew") in renamed.in_keys and ("next", "term") in renamed.in_keys


@pytest.mark.parametrize("make", [_ibrl, _td3, _rlpd])
def test_optimize_step_under_bfloat16_autocast_keeps_float32_parameters(make):
    """optim.autocast=bfloat16: the loss's forward runs its matrix products in bfloat16 (its values move off the
    float32 ones, but not far), while parameters, gradients, optimizer state and targets stay float32; without
    autocast the step is the float32 one, bit for bit."""
    from torchrl_d2r.objectives import optimize_step
    from torchrl_d2r.objectives.update import autocast_dtype

    steps = {}
    for dtype in (None, torch.bfloat16, None):
        loss = make()
        opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
        updater = SoftUpdate(loss, tau=0.1)
        torch.manual_seed(1)  # the same random heads and noise in both variants
        out = optimize_step(loss, _data(), (opt,), updater, autocast=dtype)
        params = [p.detach().clone() for p in loss.parameters()]
        assert all(p.dtype == torch.float32 for p in params)
        assert all(v.dtype == torch.float32 for s in opt.state.values() for v in s.values() if v.is_floating_point())
        steps.setdefault(dtype, []).append((out, params))
    (fp32, fp32_params), (again, again_params) = steps[None]
    (bf16, bf16_params), = steps[torch.bfloat16]
    keys = [k for k in fp32.keys() if k.startswith("loss_")]
    assert keys and all(torch.equal(fp32[k], again[k]) for k in keys)
    assert all(torch.equal(a, b) for a, b in zip(fp32_params, again_params))
    assert any(not torch.equal(fp32[k], bf16[k]) for k in keys)  # bfloat16 products: other numbers
    for k in keys:
        assert torch.allclose(bf16[k].float(), fp32[k], rtol=0.1, atol=0.05), k
    assert autocast_dtype("bfloat16") is torch.bfloat16 and autocast_dtype(None) is None
    with pytest.raises(ValueError, match="optim.autocast=bfloat16"):
        autocast_dtype("float16")


def test_bfloat16_autocast_warns_on_a_cpu_without_native_bfloat16(monkeypatch):
    from torchrl_d2r.objectives import update

    monkeypatch.setattr(update, "_native_bf16_cpu", lambda: False)
    with pytest.warns(UserWarning, match="slower than in float32; set optim.autocast=null"):
        assert update.autocast_dtype("bfloat16", "cpu") is torch.bfloat16
    monkeypatch.setattr(update, "_native_bf16_cpu", lambda: True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        update.autocast_dtype("bfloat16", "cpu")


@pytest.mark.parametrize("make", [_ibrl, _td3, _rlpd])
def test_losses_survive_pickle(make):
    """A loss travels by pickle (a multi-process or Ray trainer): the copy computes the same losses."""
    import pickle

    loss = make()
    copy = pickle.loads(pickle.dumps(loss))
    torch.manual_seed(0)
    a = loss(_data())
    torch.manual_seed(0)
    b = copy(_data())
    assert set(a.keys()) == set(b.keys())
    for key in a.keys():
        if key.startswith("loss"):
            assert torch.allclose(a[key], b[key]), key
