"""Devices and dtypes: every module and the updater follow ``.to(device)`` and dtype casts, P stays float64.

The CPU tests cast (``.float()``, ``.double()``, ``.to(dtype)``) and check that the modules still work
afterwards; the same tests run on ``"cuda"`` where it is available, with a short learning run, and
are skipped (with the reason) where it is not.
"""
from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.data import Categorical, OneHot
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import QValueActor

from torchrl_rnql.testing import assert_rel_close, cond

from torchrl_rnql import (
    OSELM,
    BehaviourSwitch,
    BoltzmannModule,
    GreedyQPolicy,
    OSELMQNet,
    OSELMUpdater,
    PerActionRLS,
    RandomHiddenLayer,
    RecursiveLeastSquares,
    RNQLLoss,
)

f32, f64 = torch.float32, torch.float64
OBS, ACT, HID = 3, 4, 12

requires_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA is not available")
DEVICES = ["cpu", pytest.param("cuda", marks=requires_cuda)]

# (name, cast, dtype the floating weights have afterwards)
CASTS = [
    ("float", lambda m: m.float(), f32),
    ("to_float32", lambda m: m.to(f32), f32),
    ("double", lambda m: m.double(), f64),
    ("to_float64", lambda m: m.to(torch.float64), f64),
]
CAST_IDS = [c[0] for c in CASTS]


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _stream(n, seed=0):
    g = _gen(seed)
    X = torch.rand(n, OBS, generator=g, dtype=f64) * 2 - 1
    T = torch.sin(X @ torch.randn(OBS, 2, generator=g, dtype=f64))
    return X, T


def _batch(n, *, seed=0, device="cpu", kind="categorical"):
    g = _gen(seed)
    index = torch.randint(0, ACT, (n,), generator=g)
    action = index if kind == "categorical" else nn.functional.one_hot(index, ACT)
    td = TensorDict(
        {
            "observation": torch.rand(n, OBS, generator=g),
            "action": action,
            ("next", "observation"): torch.rand(n, OBS, generator=g),
            ("next", "reward"): torch.randn(n, 1, generator=g),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        },
        [n],
    )
    return td.to(device)


def _pipeline(*, device="cpu", covariance="shared", dtype=f64, delay_value=False):
    net = OSELMQNet(OBS, ACT, HID, seed=0, dtype=dtype, device=device)
    actor = QValueActor(net, spec=Categorical(ACT), in_keys=["observation"])
    loss = RNQLLoss(actor, delay_value=delay_value)
    loss.make_value_estimator(gamma=0.9)
    updater = OSELMUpdater(loss, init_samples=6, alpha=0.3, covariance=covariance)
    return net, actor, loss, updater


# ----------------------------------------------------------------------------- math core
@pytest.mark.parametrize("name, cast, dtype", CASTS, ids=CAST_IDS)
def test_random_hidden_layer_follows_casts(name, cast, dtype):
    layer = RandomHiddenLayer(OBS, HID, seed=0)
    ref = layer.weight.clone()
    assert cast(layer) is layer
    assert layer.weight.dtype == layer.bias.dtype == dtype
    torch.testing.assert_close(layer.weight, ref.to(dtype))
    assert layer(torch.rand(5, OBS)).dtype == dtype
    layer.reset_parameters()  # the seeded draw, cast to the layer's dtype
    assert layer.weight.dtype == dtype and torch.equal(layer.weight, ref.to(dtype))


@pytest.mark.parametrize("name, cast, dtype", CASTS, ids=CAST_IDS)
def test_oselm_casts_keep_P_float64_and_it_still_learns(name, cast, dtype):
    X, T = _stream(120)
    model = OSELM(OBS, 2, HID, seed=0)
    model.initialize(X[:30], T[:30], alpha=1.0)
    P = model.P.clone()
    assert cast(model) is model
    assert model.P.dtype == f64 and torch.equal(model.P, P)  # not rounded through float32
    assert model.beta.dtype == model.hidden_layer.weight.dtype == dtype
    model.partial_fit(X[30:60].to(dtype), T[30:60].to(dtype))
    model.partial_fit(X[60].to(dtype), T[60].to(dtype))
    assert model.P.dtype == f64 and model.beta.dtype == dtype
    assert model.predict(X.to(dtype)).dtype == dtype
    ref = OSELM(OBS, 2, HID, seed=0)
    ref.initialize(X[:30], T[:30], alpha=1.0)
    ref.partial_fit(X[30:61], T[30:61])
    # the same least-squares problem, its rows in other chunks and (float32) H and beta rounded to dtype:
    # within dtype's eps times the conditioning of its Gram matrix (P is float64 in both)
    assert_rel_close(model.predict(X), ref.predict(X), cond(ref.P), HID, eps=torch.finfo(dtype).eps, what="Q")


def test_oselm_cast_before_initialize_and_round_trip():
    X, T = _stream(60)
    model = OSELM(OBS, 2, HID, seed=0).to(f32)
    model.initialize(X[:30].float(), T[:30].float(), alpha=1.0)
    model.partial_fit(X[30:].float(), T[30:].float())
    P = model.P.clone()
    model.double().float().double()
    assert torch.equal(model.P, P) and model.beta.dtype == f64


@pytest.mark.parametrize("name, cast, dtype", CASTS, ids=CAST_IDS)
def test_recursive_least_squares_keeps_P_float64(name, cast, dtype):
    g = _gen(1)
    H0, T0 = torch.rand(20, HID, generator=g, dtype=f64), torch.rand(20, 2, generator=g, dtype=f64)
    rls = RecursiveLeastSquares(HID, forgetting=0.99)
    beta, _ = rls.initialize(H0, T0, alpha=0.5)
    P = rls.P.clone()
    assert cast(rls) is rls
    assert rls.P.dtype == f64 and torch.equal(rls.P, P)
    beta = beta.to(dtype)
    rls.update(beta, torch.rand(3, HID, generator=g).to(dtype), torch.rand(3, 2, generator=g).to(dtype))
    rls.update_taken(beta, torch.rand(2, HID, generator=g).to(dtype), torch.tensor([0, 1]),
                     torch.rand(2, generator=g).to(dtype))
    assert rls.P.dtype == f64 and beta.dtype == dtype and rls.num_updates == 5
    assert not torch.equal(rls.P, P)


def test_recursive_least_squares_half_cast_keeps_P():
    rls = RecursiveLeastSquares(4)
    rls.initialize(torch.eye(4, dtype=f64), torch.ones(4, 1, dtype=f64))
    P = rls.P.clone()
    rls.half()
    assert rls.P.dtype == f64 and torch.equal(rls.P, P)


@pytest.mark.parametrize("name, cast, dtype", CASTS, ids=CAST_IDS)
def test_per_action_rls_keeps_every_P_float64(name, cast, dtype):
    g = _gen(2)
    rls = PerActionRLS(ACT, HID)
    beta, _ = rls.initialize(torch.rand(8, HID, generator=g, dtype=f64), torch.rand(8, ACT, generator=g, dtype=f64),
                             alpha=0.5)
    assert cast(rls) is rls
    assert all(col.P.dtype == f64 for col in rls.columns)
    beta = beta.to(dtype)
    rls.update_taken(beta, torch.rand(5, HID, generator=g).to(dtype), torch.tensor([0, 0, 1, 3, 3]),
                     torch.rand(5, generator=g).to(dtype))
    assert [col.num_updates for col in rls.columns] == [2, 1, 0, 2]
    assert all(col.P.dtype == f64 for col in rls.columns) and beta.dtype == dtype


def test_rls_inputs_on_another_device_are_an_error_naming_it():
    rls = RecursiveLeastSquares(4)
    beta, _ = rls.initialize(torch.eye(4, dtype=f64), torch.ones(4, 1, dtype=f64))
    P = rls.P.clone()
    H = torch.ones(1, 4, dtype=f64, device="meta")  # any device other than P's
    with pytest.raises(ValueError, match="H is on meta but P is on cpu"):
        rls.update(beta, H, torch.ones(1, 1, dtype=f64))
    assert torch.equal(rls.P, P) and rls.num_updates == 0


# ----------------------------------------------------------------------------- TorchRL layer
@pytest.mark.parametrize("name, cast, dtype", CASTS, ids=CAST_IDS)
def test_oselm_qnet_follows_casts(name, cast, dtype):
    net = OSELMQNet(OBS, ACT, HID, seed=0)
    with torch.no_grad():
        net.beta.copy_(torch.randn(HID, ACT, generator=_gen(0), dtype=f64))
    x = torch.rand(5, OBS, dtype=f64)
    ref = net(x)
    assert cast(net) is net
    assert net.beta.dtype == net.hidden.weight.dtype == net.hidden.bias.dtype == dtype
    assert isinstance(net.beta, nn.Parameter)
    assert net(x.float()).dtype == f32 and net(x).dtype == f64  # Q follows the input's dtype
    torch.testing.assert_close(net(x), ref, rtol=1e-5 if dtype == f32 else 0, atol=1e-5 if dtype == f32 else 0)
    net.reset_parameters()
    assert net.beta.dtype == dtype and torch.count_nonzero(net.beta) == 0


@pytest.mark.parametrize("covariance", ["shared", "per_action"])
@pytest.mark.parametrize("name, cast, dtype", CASTS, ids=CAST_IDS)
def test_updater_casts_keep_its_state_float64_and_it_still_updates(name, cast, dtype, covariance):
    net, actor, loss, updater = _pipeline(covariance=covariance)
    updater.step(_batch(4, seed=1))  # part of the initial chunk stored
    H0 = updater.init_features.clone()
    assert cast(updater) is updater
    cast(loss)  # the loss (beta, the hidden weights) is cast on its own: the updater does not own it
    for buffer_name, buffer in updater.named_buffers():
        expected = torch.int64 if buffer_name == "init_count" else f64
        assert buffer.dtype == expected, buffer_name
    assert torch.equal(updater.init_features, H0)
    assert net.beta.dtype == dtype
    metrics = updater.step(_batch(2, seed=2))  # completes the initial chunk: beta0, P0
    assert metrics["initialized"].item() == 1.0
    metrics = updater.step(_batch(5, seed=3))
    assert metrics["num_updates"].item() == 5.0 and torch.isfinite(metrics["td_loss"])
    assert net.beta.dtype == dtype and torch.count_nonzero(net.beta) > 0
    out = loss(_batch(3, seed=4))
    assert torch.isfinite(out["loss"])


def test_updater_reads_the_weights_the_loss_holds():
    """After ``loss.float()`` the network module keeps its float64 buffers; the updater uses the loss's."""
    net, actor, loss, updater = _pipeline()
    ref_net, _, ref_loss, ref_updater = _pipeline()
    loss.float()
    ref_net.float()
    data = _batch(12, seed=5)
    updater.step(data)
    # the reference network was cast as a whole: its float32 features are the ones the loss uses
    with torch.no_grad():
        H = ref_net.features(data["observation"][:6]).double()
    torch.testing.assert_close(updater.init_features, H, rtol=0, atol=0)


def test_batch_on_another_device_is_an_error_naming_the_key():
    net, actor, loss, updater = _pipeline()
    updater.step(_batch(6, seed=1))
    beta = net.beta.detach().clone()
    td = _batch(2, seed=2).clear_device_()  # a tensordict without a device holds any tensor
    td["next", "reward"] = td["next", "reward"].to("meta")
    with pytest.raises(ValueError, match="'next', 'reward'.*on meta"):
        updater.step(td)
    assert torch.equal(net.beta.detach(), beta) and updater.num_updates == 0


def test_updater_and_loss_on_different_devices_is_an_error():
    net, actor, loss, updater = _pipeline()
    updater.step(_batch(6, seed=1))
    beta = net.beta.detach().clone()
    updater.to("meta")  # any device other than the loss's
    with pytest.raises(RuntimeError, match="move both"):
        updater.step(_batch(2, seed=2))
    assert torch.equal(net.beta.detach(), beta)


@pytest.mark.parametrize("name, cast, dtype", CASTS, ids=CAST_IDS)
def test_boltzmann_module_keeps_its_schedule_float64(name, cast, dtype):
    spec = OneHot(ACT)
    module = BoltzmannModule(spec, temperature=2.0, temperature_min=0.1, decay=0.99)
    ref = BoltzmannModule(spec, temperature=2.0, temperature_min=0.1, decay=0.99)
    module.step(10)
    ref.step(10)
    assert cast(module) is module
    for buffer_name, buffer in module.named_buffers():
        assert buffer.dtype == (torch.int64 if buffer_name == "frames" else f64), buffer_name
    module.step(25)
    ref.step(25)
    assert module.temperature == ref.temperature  # bit for bit: the schedule ignores the cast
    td = TensorDict(action_value=torch.randn(6, ACT).to(dtype), batch_size=[6])
    td["action"] = nn.functional.one_hot(td["action_value"].argmax(-1), ACT)
    with set_exploration_type(ExplorationType.RANDOM):
        out = module(td)
    assert out["action"].shape == (6, ACT) and (out["action"].sum(-1) == 1).all()


@pytest.mark.parametrize("name, cast, dtype", CASTS, ids=CAST_IDS)
def test_behaviour_switch_and_greedy_policy_follow_casts(name, cast, dtype):
    avoid, goal = OSELMQNet(5, 3, 8, seed=0), OSELMQNet(2, 3, 8, seed=1)
    with torch.no_grad():
        avoid.beta.copy_(torch.randn(8, 3, generator=_gen(0), dtype=f64))
        goal.beta.copy_(torch.randn(8, 3, generator=_gen(1), dtype=f64))
    switch = BehaviourSwitch(avoid, goal, Categorical(3), num_ranges=5, sensor_range=40.0)
    assert cast(switch) is switch
    assert avoid.beta.dtype == goal.hidden.weight.dtype == dtype
    obs = torch.rand(4, 7)
    out = switch(TensorDict(observation=obs, batch_size=[4]))
    policy = switch.numpy_policy()
    assert [policy(o) for o in obs.numpy()] == out["action"].tolist()
    assert GreedyQPolicy(avoid).weight.dtype.name == "float64"


# ----------------------------------------------------------------------------- CUDA (and CPU)
@pytest.mark.parametrize("device", DEVICES)
def test_every_module_moves_to_the_device(device):
    net, actor, loss, updater = _pipeline(covariance="per_action")
    explore = BoltzmannModule(Categorical(ACT))
    oselm = OSELM(OBS, 2, HID, seed=0)
    rls, per_action = RecursiveLeastSquares(HID), PerActionRLS(ACT, HID)
    for module in (actor, loss, updater, explore, oselm, rls, per_action):
        module.to(device)
    target = torch.device(device)
    for module in (actor, loss, updater, explore, oselm, rls, per_action):
        for name, tensor in [*module.named_parameters(), *module.named_buffers()]:
            assert tensor.device.type == target.type, (type(module).__name__, name)
    for name, value in loss.value_network_params.items(True, True):
        assert value.device.type == target.type, name
    assert all(col.P.dtype == f64 for col in updater.rls.columns)
    assert updater.init_features.dtype == f64


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("move", ["build_on_device", "move_after_building"])
@pytest.mark.parametrize("covariance", ["shared", "per_action"])
def test_short_learning_run_on_the_device_matches_the_cpu(device, move, covariance):
    data = [_batch(6, seed=0)] + [_batch(1 + t % 3, seed=1 + t) for t in range(25)]

    def run(device, move):
        torch.manual_seed(0)
        if move == "build_on_device":
            net, actor, loss, updater = _pipeline(device=device, covariance=covariance, delay_value=True)
        else:
            net, actor, loss, updater = _pipeline(covariance=covariance, delay_value=True)
            actor.to(device)
            loss.to(device)
            updater.to(device)
        from torchrl.objectives import SoftUpdate

        target = SoftUpdate(loss, tau=0.2)
        explore = BoltzmannModule(Categorical(ACT), temperature=1.0, device=device)
        policy = TensorDictSequential(actor, explore)
        for td in data:
            td = td.to(device)
            with torch.no_grad():
                policy(td.exclude("action"))  # the behaviour policy runs on the device too
            metrics = updater.step(td)
            target.step()
            explore.step(td.shape[0])
        out = loss(_batch(5, seed=99, device=device))
        return net, updater, metrics, out

    net, updater, metrics, out = run(device, move)
    ref_net, ref_updater, ref_metrics, ref_out = run("cpu", "build_on_device")
    assert net.beta.device.type == torch.device(device).type
    assert updater.initialized and metrics["num_updates"].item() == ref_metrics["num_updates"].item()
    torch.testing.assert_close(net.beta.detach().cpu(), ref_net.beta.detach(), rtol=1e-8, atol=1e-8)
    torch.testing.assert_close(out["loss"].cpu(), ref_out["loss"], rtol=1e-5, atol=1e-6)


@requires_cuda
def test_cuda_casts_keep_P_float64_on_the_device():
    X, T = _stream(60)
    model = OSELM(OBS, 2, HID, seed=0).to("cuda").float()
    assert model.P.device.type == "cuda" and model.P.dtype == f64 and model.beta.dtype == f32
    model.initialize(X[:30].float().cuda(), T[:30].float().cuda(), alpha=1.0)
    model.partial_fit(X[30:].float().cuda(), T[30:].float().cuda())
    ref = OSELM(OBS, 2, HID, seed=0)
    ref.initialize(X[:30], T[:30], alpha=1.0)
    ref.partial_fit(X[30:], T[30:])
    torch.testing.assert_close(model.predict(X.float().cuda()).double().cpu(), ref.predict(X), rtol=1e-4, atol=1e-4)
    back = copy.deepcopy(model).cpu()
    assert back.P.device.type == "cpu" and torch.equal(back.P, model.P.cpu())


@requires_cuda
def test_cuda_moving_only_the_network_after_building_the_loss_is_refused():
    """A TorchRL loss holds its own copy of the network's buffers: ``actor.to`` does not move them."""
    net, actor, loss, updater = _pipeline()
    updater.step(_batch(6, seed=1))
    actor.to("cuda")
    state = copy.deepcopy(updater.state_dict())
    with pytest.raises(RuntimeError):
        updater.step(_batch(2, seed=2, device="cuda"))
    for key, value in updater.state_dict().items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value.cpu(), state[key].cpu()), key
    loss.to("cuda")
    updater.to("cuda")
    metrics = updater.step(_batch(2, seed=2, device="cuda"))
    assert metrics["num_updates"].item() == 2.0
