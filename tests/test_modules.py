"""Tests of torchrl_rnql.modules: OSELMQNet (eq. 10-12) and BoltzmannModule (eq. 19-20)."""
from __future__ import annotations

import math

import pytest
import torch
from scipy import stats
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.data import Categorical, OneHot
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import QValueActor

from torchrl_rnql import BoltzmannModule, OSELMQNet


class TestOSELMQNet:
    def test_q_is_features_times_beta(self):
        net = OSELMQNet(3, 4, 16, seed=0)
        with torch.no_grad():
            net.beta.copy_(torch.randn(16, 4, dtype=torch.float64))
        x = torch.randn(5, 3, dtype=torch.float64)
        torch.testing.assert_close(net(x), net.features(x) @ net.beta, rtol=0, atol=0)
        assert net.features(x).shape == (5, 16) and net.features(x).dtype == torch.float64

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_output_dtype_follows_input(self, dtype):
        net = OSELMQNet(3, 2, 8, seed=0)
        assert net(torch.zeros(2, 3, dtype=dtype)).dtype == dtype
        assert net.beta.dtype == torch.float64

    def test_hidden_weights_are_buffers_and_beta_a_parameter(self):
        net = OSELMQNet(3, 2, 8, seed=0)
        assert [name for name, _ in net.named_parameters()] == ["beta"]
        assert {name for name, _ in net.named_buffers()} == {"hidden.weight", "hidden.bias"}
        assert isinstance(net.beta, nn.Parameter) and net.beta.requires_grad
        assert torch.count_nonzero(net.beta) == 0  # zero Q prior (spec §2)

    def test_trainable_hidden_makes_parameters(self):
        net = OSELMQNet(3, 2, 8, seed=0, trainable_hidden=True)
        assert {name for name, _ in net.named_parameters()} == {"beta", "hidden.weight", "hidden.bias"}

    def test_seed_determines_the_hidden_layer(self):
        a, b, c = OSELMQNet(3, 2, 8, seed=1), OSELMQNet(3, 2, 8, seed=1), OSELMQNet(3, 2, 8, seed=2)
        assert torch.equal(a.hidden.weight, b.hidden.weight)
        assert not torch.equal(a.hidden.weight, c.hidden.weight)

    @pytest.mark.parametrize("spec", [OneHot(3), Categorical(3)])
    def test_drops_into_qvalue_actor(self, spec):
        net = OSELMQNet(4, 3, 16, seed=0)
        with torch.no_grad():
            net.beta.copy_(torch.randn(16, 3, dtype=torch.float64))
        actor = QValueActor(net, spec=spec, in_keys=["observation"])
        td = actor(TensorDict(observation=torch.randn(6, 4), batch_size=[6]))
        greedy = td["action_value"].argmax(-1)
        action = td["action"] if isinstance(spec, Categorical) else td["action"].argmax(-1)
        assert torch.equal(action, greedy)
        assert td["action_value"].dtype == torch.float32

    @pytest.mark.parametrize("trainable_hidden", [False, True])
    def test_reset_parameters_returns_to_the_seeded_start(self, trainable_hidden):
        net = OSELMQNet(3, 2, 8, seed=4, trainable_hidden=trainable_hidden, dtype=torch.float32)
        fresh = OSELMQNet(3, 2, 8, seed=4, trainable_hidden=trainable_hidden, dtype=torch.float32)
        tensors = [net.beta, net.hidden.weight, net.hidden.bias]
        with torch.no_grad():
            for t in tensors:
                t.add_(torch.randn_like(t))
        net.reset_parameters()
        assert torch.count_nonzero(net.beta) == 0  # the zero Q prior again
        assert torch.equal(net.hidden.weight, fresh.hidden.weight)
        assert torch.equal(net.hidden.bias, fresh.hidden.bias)
        # in place: same tensors, dtype and kind (parameter or buffer) as before
        assert [net.beta, net.hidden.weight, net.hidden.bias] == tensors
        assert net.beta.dtype == net.hidden.weight.dtype == torch.float32
        assert isinstance(net.beta, nn.Parameter) and net.beta.requires_grad
        assert {n for n, _ in net.named_parameters()} == {n for n, _ in fresh.named_parameters()}

    def test_reset_parameters_without_a_seed_draws_afresh(self):
        torch.manual_seed(0)
        net = OSELMQNet(3, 2, 8)
        weight = net.hidden.weight.clone()
        net.reset_parameters()
        assert not torch.equal(net.hidden.weight, weight)
        assert bool((net.hidden.weight.abs() <= 1).all())

    def test_reset_parameters_through_the_qvalue_actor(self):
        net = OSELMQNet(3, 2, 8, seed=1)
        actor = QValueActor(net, spec=Categorical(2), in_keys=["observation"])
        with torch.no_grad():
            net.beta.fill_(3.0)
        actor.reset_parameters_recursive()
        assert torch.count_nonzero(net.beta) == 0

    @pytest.mark.parametrize("activation", ["sigmoid", "tanh", "rbf"])
    def test_activations(self, activation):
        net = OSELMQNet(2, 2, 8, activation=activation, seed=0)
        assert torch.isfinite(net.features(torch.randn(4, 2))).all()


def _boltzmann_td(q: torch.Tensor, n: int, spec) -> TensorDict:
    q = q.expand(n, -1).clone()
    td = TensorDict(action_value=q, batch_size=[n])
    greedy = q.argmax(-1)
    td["action"] = greedy if isinstance(spec, Categorical) else nn.functional.one_hot(greedy, q.shape[-1])
    return td


def _counts(action: torch.Tensor, spec, m: int) -> torch.Tensor:
    index = action if isinstance(spec, Categorical) else action.argmax(-1)
    return torch.bincount(index.reshape(-1), minlength=m)


class TestBoltzmannModule:
    @pytest.mark.parametrize("spec", [OneHot(4), Categorical(4)], ids=["one_hot", "categorical"])
    @pytest.mark.parametrize("temperature", [0.5, 2.0])
    def test_sampling_frequencies_match_softmax(self, spec, temperature):
        torch.manual_seed(0)
        q = torch.tensor([[0.0, 0.5, 1.0, -1.0]])
        module = BoltzmannModule(spec, temperature=temperature, temperature_min=temperature)
        n = 20_000
        with set_exploration_type(ExplorationType.RANDOM):
            td = module(_boltzmann_td(q, n, spec))
        if isinstance(spec, OneHot):
            assert td["action"].shape == (n, 4) and (td["action"].sum(-1) == 1).all()
        else:
            assert td["action"].shape == (n,)
        counts = _counts(td["action"], spec, 4).numpy()
        expected = torch.softmax(q[0].double() / temperature, -1).numpy() * n
        assert stats.chisquare(counts, expected).pvalue > 1e-3

    @pytest.mark.parametrize("spec", [OneHot(4), Categorical(4)], ids=["one_hot", "categorical"])
    def test_action_mask(self, spec):
        torch.manual_seed(1)
        q = torch.tensor([[0.0, 0.5, 1.0, -1.0]])
        module = BoltzmannModule(spec, temperature=1.0, action_mask_key="action_mask")
        n = 20_000
        td = _boltzmann_td(q, n, spec)
        mask = torch.tensor([True, False, True, True]).expand(n, 4)
        td["action_mask"] = mask
        with set_exploration_type(ExplorationType.RANDOM):
            td = module(td)
        counts = _counts(td["action"], spec, 4).numpy()
        assert counts[1] == 0
        p = torch.softmax(q[0].double().masked_fill(~mask[0], -math.inf), -1).numpy()
        keep = [0, 2, 3]
        assert stats.chisquare(counts[keep], p[keep] * n).pvalue > 1e-3

    def test_fully_masked_row_raises(self):
        module = BoltzmannModule(Categorical(2), action_mask_key="mask")
        td = _boltzmann_td(torch.zeros(1, 2), 2, Categorical(2))
        td["mask"] = torch.tensor([[True, False], [False, False]])
        with set_exploration_type(ExplorationType.RANDOM), pytest.raises(ValueError, match="mask"):
            module(td)

    @pytest.mark.parametrize("spec", [OneHot(3), Categorical(3)], ids=["one_hot", "categorical"])
    def test_deterministic_mode_is_greedy(self, spec):
        net = OSELMQNet(2, 3, 8, seed=0)
        with torch.no_grad():
            net.beta.copy_(torch.randn(8, 3, dtype=torch.float64))
        policy = TensorDictSequential(
            QValueActor(net, spec=spec, in_keys=["observation"]), BoltzmannModule(spec, temperature=100.0)
        )
        td = TensorDict(observation=torch.randn(200, 2), batch_size=[200])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = policy(td.clone())
        action = out["action"] if isinstance(spec, Categorical) else out["action"].argmax(-1)
        assert torch.equal(action, out["action_value"].argmax(-1))
        torch.manual_seed(0)
        with set_exploration_type(ExplorationType.RANDOM):
            out = policy(td.clone())
        action = out["action"] if isinstance(spec, Categorical) else out["action"].argmax(-1)
        assert not torch.equal(action, out["action_value"].argmax(-1))  # T = 100: near-uniform

    def test_annealing_schedule(self):
        module = BoltzmannModule(Categorical(2), temperature=1.0, temperature_min=0.02, decay=0.999)
        assert module.temperature == 1.0
        module.step(1)
        assert module.temperature == pytest.approx(0.999, rel=1e-15)
        module.step(999)
        assert module.temperature == pytest.approx(0.999**1000, rel=1e-12)
        module.step(10_000)
        assert module.temperature == 0.02

    def test_state_dict_roundtrip(self):
        a = BoltzmannModule(Categorical(2), decay=0.99)
        a.step(37)
        b = BoltzmannModule(Categorical(2), decay=0.99)
        b.load_state_dict(a.state_dict())
        assert b.temperature == a.temperature and int(b.frames) == 37

    def test_rejects_bad_arguments(self):
        with pytest.raises(ValueError):
            BoltzmannModule(Categorical(2), temperature=0.0)
        with pytest.raises(ValueError):
            BoltzmannModule(Categorical(2), temperature=0.1, temperature_min=0.5)
        with pytest.raises(ValueError):
            BoltzmannModule(Categorical(2), decay=1.5)
