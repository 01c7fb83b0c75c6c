"""Tests of torchrl_rnql.objectives: RNQLLoss (eq. 14 targets), OSELMUpdater (spec §2-3), BPQL."""
from __future__ import annotations

import copy
import inspect
import io

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Categorical, MultiOneHot, OneHot
from torchrl.envs import GymWrapper
from torchrl.modules import MLP, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate

from torchrl_rnql.testing import assert_rel_close, cond

from torchrl_rnql import (
    BoltzmannModule,
    lsqi,
    make_bpql,
    OSELMQNet,
    OSELMUpdater,
    RNQLLoss,
)

OBS, ACT, HID = 3, 4, 16


def _spec(kind: str):
    return OneHot(ACT) if kind == "one_hot" else Categorical(ACT)


def _actor(kind: str, *, seed: int = 0, in_key="observation", action_value_key=None, random_beta=False):
    net = OSELMQNet(OBS, ACT, HID, seed=seed)
    if random_beta:
        with torch.no_grad():
            net.beta.copy_(torch.randn(HID, ACT, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)))
    kwargs = {} if action_value_key is None else {"action_value_key": action_value_key}
    return QValueActor(net, spec=_spec(kind), in_keys=[in_key], **kwargs), net


def _batch(kind: str, n: int = 5, *, seed: int = 0, keys: dict | None = None) -> TensorDict:
    """n random transitions; ``keys`` renames observation/action/reward/done/terminated."""
    g = torch.Generator().manual_seed(seed)
    k = {"observation": "observation", "action": "action", "reward": "reward", "done": "done",
         "terminated": "terminated", **(keys or {})}
    index = torch.randint(0, ACT, (n,), generator=g)
    action = index if kind == "categorical" else torch.nn.functional.one_hot(index, ACT)
    td = TensorDict(batch_size=[n])
    td[k["observation"]] = torch.rand(n, OBS, generator=g)
    td[k["action"]] = action
    td["next", k["observation"]] = torch.rand(n, OBS, generator=g)
    td["next", k["reward"]] = torch.randn(n, 1, generator=g)
    td["next", k["done"]] = torch.zeros(n, 1, dtype=torch.bool)
    td["next", k["terminated"]] = torch.zeros(n, 1, dtype=torch.bool)
    return td


KINDS = ["one_hot", "categorical"]


class TestRNQLLossKeys:
    def test_default_keys_match_dqnloss(self):
        actor, _ = _actor("one_hot")
        rnql, dqn = RNQLLoss(actor, delay_value=False), DQNLoss(actor, delay_value=False)
        assert rnql.tensor_keys == dqn.tensor_keys
        assert RNQLLoss.default_value_estimator == DQNLoss.default_value_estimator

    @pytest.mark.parametrize("kind", KINDS)
    @pytest.mark.parametrize(
        "keys",
        [
            {"reward": "reward2", "done": "done2", "terminated": "terminated2"},
            {"reward": ("nested", "reward"), "done": ("nested", "done"), "terminated": ("nested", "terminated")},
            {"action": ("agent", "action")},
        ],
        ids=["renamed", "nested", "nested_action"],
    )
    def test_set_keys_renamed_and_nested(self, kind, keys):
        actor, _ = _actor(kind, random_beta=True)
        ref = RNQLLoss(actor, delay_value=False)
        ref.make_value_estimator(gamma=0.9)
        expected = ref(_batch(kind))["loss"]

        actor2, _ = _actor(kind, random_beta=True)
        loss = RNQLLoss(actor2, delay_value=False)
        loss.set_keys(**keys)
        loss.make_value_estimator(gamma=0.9)
        td = _batch(kind, keys=keys)
        out = loss(td)
        torch.testing.assert_close(out["loss"], expected)
        assert "td_error" in td.keys()
        for name in ("reward", "done", "terminated"):
            if name in keys:
                assert getattr(loss.value_estimator.tensor_keys, name) == keys[name]

    @pytest.mark.parametrize("kind", KINDS)
    def test_renamed_observation_and_action_value_keys(self, kind):
        actor, _ = _actor(kind, random_beta=True, in_key=("obs", "state"), action_value_key="q")
        loss = RNQLLoss(actor, delay_value=False)
        loss.set_keys(action_value="q", priority="prio")
        loss.make_value_estimator(gamma=0.9)
        td = _batch(kind, keys={"observation": ("obs", "state")})
        out = loss(td)
        assert torch.isfinite(out["loss"]) and "prio" in td.keys()

    @pytest.mark.parametrize("kind", KINDS)
    @pytest.mark.parametrize("delay_value", [False, True])
    def test_loss_equals_dqnloss(self, kind, delay_value):
        actor, _ = _actor(kind, random_beta=True)
        rnql = RNQLLoss(actor, delay_value=delay_value)
        dqn = DQNLoss(actor, delay_value=delay_value)
        for loss in (rnql, dqn):
            loss.make_value_estimator(gamma=0.8)
            if delay_value:
                SoftUpdate(loss, eps=0.5)
        td = _batch(kind, n=7)
        torch.testing.assert_close(rnql(td.clone())["loss"], dqn(td.clone())["loss"].detach())


    def test_without_tensordict(self):
        actor, _ = _actor("one_hot", random_beta=True)
        loss = RNQLLoss(actor, delay_value=False)
        loss.set_keys(reward="reward2")
        loss.make_value_estimator(gamma=0.9)
        td = _batch("one_hot", n=1, keys={"reward": "reward2"})[0]
        kwargs = {"observation": td["observation"], "next_observation": td["next", "observation"],
                  "next_reward2": td["next", "reward2"], "next_done": td["next", "done"],
                  "next_terminated": td["next", "terminated"], "action": td["action"]}
        torch.testing.assert_close(loss(**kwargs), loss(td)["loss"])


class TestRNQLLossDropIn:
    """RNQLLoss takes DQNLoss's arguments with DQNLoss's defaults; what RNQL cannot do is an error."""

    def test_signature_matches_dqnloss(self):
        ours = inspect.signature(RNQLLoss.__init__).parameters
        theirs = inspect.signature(DQNLoss.__init__).parameters
        assert list(ours) == list(theirs)
        for name, param in theirs.items():
            assert ours[name].kind == param.kind, name
            assert ours[name].default == param.default, name

    @pytest.mark.parametrize(
        "target_updater",
        [lambda loss: SoftUpdate(loss, tau=0.5), lambda loss: HardUpdate(loss, value_network_update_interval=2)],
        ids=["soft", "hard"],
    )
    def test_default_keeps_a_target_network(self, target_updater):
        actor, net = _actor("categorical", random_beta=True)
        loss = RNQLLoss(actor)
        assert loss.delay_value and DQNLoss(actor).delay_value
        target_updater(loss)  # raised "Did not find any target parameters" with delay_value=False
        target = loss.target_value_network_params.get(("module", "0", "module", "beta"))
        assert torch.equal(target, net.beta.detach()) and target.data_ptr() != net.beta.data_ptr()

    @pytest.mark.parametrize("loss_function", ["l1", "smooth_l1", None])
    def test_loss_function_other_than_l2_is_an_error(self, loss_function):
        actor, _ = _actor("categorical")
        with pytest.raises(ValueError, match="loss_function"):
            RNQLLoss(actor, loss_function=loss_function)
        assert RNQLLoss(actor, loss_function="l2").loss_function == "l2"

    def test_other_action_spaces_are_an_error(self):
        net = OSELMQNet(OBS, 4, HID, seed=0)
        actor = QValueActor(net, spec=MultiOneHot([2, 2]), in_keys=["observation"])
        with pytest.raises(ValueError, match="one-hot and categorical"):
            RNQLLoss(actor)

    def test_bad_reduction_is_an_error(self):
        actor, _ = _actor("categorical")
        with pytest.raises(ValueError, match="reduction"):
            RNQLLoss(actor, reduction="max")

    def test_gamma_keyword_is_refused_as_by_dqnloss(self):
        actor, _ = _actor("categorical")
        with pytest.raises(TypeError) as theirs:
            DQNLoss(actor, gamma=0.9)
        with pytest.raises(TypeError) as ours:
            RNQLLoss(actor, gamma=0.9)
        assert str(ours.value) == str(theirs.value)

    def test_priority_key_keyword_is_refused_as_by_dqnloss(self):
        actor, _ = _actor("categorical")
        with pytest.raises(RuntimeError) as theirs:
            DQNLoss(actor, priority_key="prio")
        with pytest.raises(RuntimeError) as ours:
            RNQLLoss(actor, priority_key="prio")
        assert str(ours.value) == str(theirs.value)
        loss = RNQLLoss(actor, delay_value=False)
        loss.set_keys(priority="prio")
        td = _batch("categorical")
        loss(td)
        assert "prio" in td.keys() and "td_error" not in td.keys()

    @pytest.mark.parametrize("kind", KINDS)
    @pytest.mark.parametrize("wrap", [True, False], ids=["qvalue_actor", "plain_module"])
    def test_any_q_network_gives_dqnloss_values(self, kind, wrap):
        torch.manual_seed(0)
        mlp = MLP(in_features=OBS, out_features=ACT, num_cells=[8])
        network = QValueActor(mlp, spec=_spec(kind), in_keys=["observation"]) if wrap else mlp
        rnql = RNQLLoss(network, action_space=kind)
        dqn = DQNLoss(network, action_space=kind)
        for loss in (rnql, dqn):
            SoftUpdate(loss, eps=0.5)
        td = _batch(kind, n=6)
        td_rnql, td_dqn = td.clone(), td.clone()
        out = rnql(td_rnql)["loss"]
        torch.testing.assert_close(out, dqn(td_dqn)["loss"].detach())
        assert not out.requires_grad
        torch.testing.assert_close(td_rnql["td_error"], td_dqn["td_error"])

    def test_reset_parameters_recursive_with_an_oselm_network(self):
        actor, net = _actor("categorical", random_beta=True)
        loss = RNQLLoss(actor)
        fresh = OSELMQNet(OBS, ACT, HID, seed=0)
        with torch.no_grad():
            for params in (loss.value_network_params, loss.target_value_network_params):
                for _, value in params.items(True, True):
                    value += 1000
        loss.reset_parameters_recursive()
        for params in (loss.value_network_params, loss.target_value_network_params):
            assert torch.count_nonzero(params.get(("module", "0", "module", "beta"))) == 0
            assert torch.equal(params.get(("module", "0", "module", "hidden", "weight")), fresh.hidden.weight)
            assert torch.equal(params.get(("module", "0", "module", "hidden", "bias")), fresh.hidden.bias)
        assert torch.count_nonzero(net.beta) == 0


class TestTDTarget:
    @pytest.mark.parametrize("kind", KINDS)
    def test_target_by_hand_terminal_vs_truncated(self, kind):
        actor, net = _actor(kind, random_beta=True)
        loss = RNQLLoss(actor, delay_value=False)  # the paper: bootstrap from the online network
        gamma = 0.7
        loss.make_value_estimator(gamma=gamma)
        td = _batch(kind, n=3)
        # row 0: ongoing; row 1: terminated (no bootstrap); row 2: truncated (done, not terminated)
        td["next", "done"] = torch.tensor([[False], [True], [True]])
        td["next", "terminated"] = torch.tensor([[False], [True], [False]])
        with torch.no_grad():
            q_next = net(td["next", "observation"]).max(-1).values
            r = td["next", "reward"].squeeze(-1)
            expected = torch.stack([r[0] + gamma * q_next[0], r[1], r[2] + gamma * q_next[2]])
            torch.testing.assert_close(loss.value_target(td), expected)

            index = td["action"] if kind == "categorical" else td["action"].argmax(-1)
            pred = net(td["observation"]).gather(-1, index.unsqueeze(-1)).squeeze(-1)
        out = loss(td)
        torch.testing.assert_close(td["td_error"].squeeze(-1), (pred - expected).pow(2))
        torch.testing.assert_close(out["loss"], (pred - expected).pow(2).mean())

    def test_forward_has_no_side_effects_on_the_weights(self):
        actor, net = _actor("categorical", random_beta=True)
        loss = RNQLLoss(actor, delay_value=False)
        loss.make_value_estimator(gamma=0.9)
        before = copy.deepcopy(loss.state_dict())
        out = loss(_batch("categorical"))
        assert not out["loss"].requires_grad
        for key, value in loss.state_dict().items():
            assert torch.equal(value, before[key]), key

    def test_double_dqn_target(self):
        actor, net = _actor("categorical", random_beta=True)
        loss = RNQLLoss(actor, delay_value=True, double_dqn=True)
        loss.make_value_estimator(gamma=0.5)
        HardUpdate(loss, value_network_update_interval=1)
        target_beta = torch.randn(HID, ACT, dtype=torch.float64)
        key = next(k for k, v in loss.target_value_network_params.items(True, True) if v.shape == (HID, ACT))
        loss.target_value_network_params.get(key).data.copy_(target_beta)
        td = _batch("categorical", n=4)
        with torch.no_grad():
            h = net.features(td["next", "observation"])
            a_star = (h @ net.beta).argmax(-1, keepdim=True)
            expected = td["next", "reward"].squeeze(-1) + 0.5 * (h @ target_beta).gather(-1, a_star).squeeze(-1)
        torch.testing.assert_close(loss.value_target(td), expected.float())


def _updater(kind="categorical", *, init_samples=6, alpha=0.3, delay_value=False, **kwargs):
    actor, net = _actor(kind)
    loss = RNQLLoss(actor, delay_value=delay_value)
    loss.make_value_estimator(gamma=0.9)
    # the shared-P, whole-batch updater these tests were written for (the defaults are per-action, row by row)
    kwargs = {"covariance": "shared", "chunk_size": None, **kwargs}
    return OSELMUpdater(loss, init_samples=init_samples, alpha=alpha, **kwargs), loss, net


METRICS = {"td_loss", "q_values", "lsqi_lambda", "trace_P", "initialized", "init_progress", "num_updates"}


class TestOSELMUpdater:
    @pytest.mark.parametrize("kind", KINDS)
    @pytest.mark.parametrize("init", ["lsqi", "original"])
    def test_initialisation_phase_one_transition_at_a_time(self, kind, init):
        n0 = 6 if init == "lsqi" else HID + 4
        updater, loss, net = _updater(kind, init_samples=n0, init=init)
        data = _batch(kind, n=n0)
        for j in range(n0):
            metrics = updater.step(data[j : j + 1])  # a [1] batch, as a Collector gives
            assert set(metrics.keys()) == METRICS
            assert updater.initialized == (j == n0 - 1)
            assert metrics["init_progress"].item() == pytest.approx((j + 1) / n0)
        index = data["action"] if kind == "categorical" else data["action"].argmax(-1)
        T0 = torch.zeros(n0, ACT, dtype=torch.float64)
        T0[torch.arange(n0), index] = data["next", "reward"].squeeze(-1).double()  # T0[j, a_j] = r_j
        H0 = net.features(data["observation"])
        if init == "lsqi":
            beta0, lam = lsqi(H0, T0, 0.3)
            assert lam > 0 and metrics["lsqi_lambda"].item() == pytest.approx(lam)
            G0 = H0.T @ H0 + lam * torch.eye(HID, dtype=torch.float64)
        else:
            beta0 = torch.linalg.pinv(H0) @ T0
            G0 = H0.T @ H0
            assert metrics["lsqi_lambda"].item() == 0.0
        k = cond(G0)
        assert_rel_close(net.beta, beta0, k, HID, what="beta0")
        assert_rel_close(updater.rls.P, torch.linalg.inv(G0), k, HID, what="P0")

    def test_original_init_with_fewer_samples_than_nodes_is_the_pseudo_inverse(self):
        n0 = HID // 2  # N0 = L/2: H0^T H0 is singular, the original start uses pinv (spec §2)
        updater, loss, net = _updater(init="original", init_samples=n0)
        data = _batch("categorical", n=n0)
        updater.step(data)
        assert updater.initialized
        T0 = torch.zeros(n0, ACT, dtype=torch.float64)
        T0[torch.arange(n0), data["action"]] = data["next", "reward"].squeeze(-1).double()
        H0 = net.features(data["observation"]).double()
        assert_rel_close(net.beta, torch.linalg.pinv(H0) @ T0, cond(H0 @ H0.T), HID, what="beta0")  # H0 H0^T: N0 < L
        torch.linalg.cholesky(updater.rls.P)

    @pytest.mark.parametrize("kind", KINDS)
    @pytest.mark.parametrize("eta", [1.0, 0.5])
    def test_sequential_update_moves_only_the_taken_action(self, kind, eta):
        updater, loss, net = _updater(kind, eta=eta)
        updater.step(_batch(kind, n=6, seed=1))
        td = _batch(kind, n=1, seed=2)
        a = int(td["action"].reshape(-1)[0]) if kind == "categorical" else int(td["action"].argmax(-1))
        with torch.no_grad():
            h = net.features(td["observation"])[0]
            q_old = h @ net.beta
            y = loss.value_target(td).double()[0]
            P = updater.rls.P.clone()
            beta_old = net.beta.detach().clone()
        metrics = updater.step(td)
        assert metrics["td_loss"].item() == pytest.approx(float((y - q_old[a]) ** 2))
        untaken = [j for j in range(ACT) if j != a]
        assert torch.equal(net.beta.detach()[:, untaken], beta_old[:, untaken])  # not written at all
        # RLS: the new prediction moves by the gain h^T P h / (1 + h^T P h) of the eq. 14 step
        hPh = h @ P @ h
        q_new = h @ net.beta.detach()
        expected = q_old[a] + hPh / (1 + hPh) * eta * (y - q_old[a])
        # a dot product h . beta_a has the condition number sum |h_i beta_ia| / |h . beta_a|
        k = float((h.abs() @ net.beta.detach().abs())[a] / q_new[a].abs())
        assert_rel_close(q_new[a], expected, k, HID, what="Q(s, a) after the step")

    def test_chunk_overflowing_the_initial_phase(self):
        updater, loss, net = _updater(init_samples=6)
        metrics = updater.step(_batch("categorical", n=10))
        assert updater.initialized and metrics["num_updates"].item() == 4
        assert torch.equal(updater.init_count, torch.tensor(6))

    def test_chunk_size_one_equals_sequential_steps(self):
        a, _, net_a = _updater(chunk_size=1)
        b, _, net_b = _updater()
        data = _batch("categorical", n=16, seed=3)
        a.step(data)
        b.step(data[:6])
        for j in range(6, 16):
            b.step(data[j : j + 1])
        torch.testing.assert_close(net_a.beta, net_b.beta, rtol=0, atol=0)

    def test_initialisation_copies_beta0_to_the_target_network(self):
        updater, loss, net = _updater(delay_value=True)
        HardUpdate(loss, value_network_update_interval=1000)
        updater.step(_batch("categorical", n=6))
        target = loss.target_value_network_params.get(updater._beta_key)
        assert torch.equal(target, net.beta.detach()) and target.data_ptr() != net.beta.data_ptr()

    def test_default_loss_keeps_the_target_at_beta0_until_the_target_updater_steps(self):
        actor, net = _actor("categorical")
        loss = RNQLLoss(actor)  # delay_value=True, as DQNLoss
        loss.make_value_estimator(gamma=0.9)
        target_updater = SoftUpdate(loss, tau=0.5)
        updater = OSELMUpdater(loss, init_samples=6, alpha=0.3, covariance="shared", chunk_size=None)
        updater.step(_batch("categorical", n=6))
        beta0 = net.beta.detach().clone()
        target = loss.target_value_network_params.get(updater._beta_key)
        assert torch.equal(target, beta0)
        td = _batch("categorical", n=4, seed=9)
        with torch.no_grad():
            expected = td["next", "reward"].squeeze(-1).double() + 0.9 * (
                net.features(td["next", "observation"]) @ beta0
            ).max(-1).values
        # TorchRL computes the target in float32 (reward, gamma): float32's rounding of r + gamma max Q
        assert_rel_close(loss.value_target(td), expected, 1.0, 2, eps=torch.finfo(torch.float32).eps, what="target")
        updater.step(td)
        assert not torch.equal(net.beta.detach(), beta0) and torch.equal(target, beta0)
        target_updater.step()
        torch.testing.assert_close(target, 0.5 * beta0 + 0.5 * net.beta.detach())

    @pytest.mark.parametrize("updater_cls", [HardUpdate, SoftUpdate])
    def test_target_updaters_track_beta(self, updater_cls):
        updater, loss, net = _updater(delay_value=True)
        target_updater = (
            HardUpdate(loss, value_network_update_interval=1) if updater_cls is HardUpdate
            else SoftUpdate(loss, tau=0.5)
        )
        updater.step(_batch("categorical", n=8))  # the start copies beta0 to the target
        updater.step(_batch("categorical", n=4, seed=9))
        target = loss.target_value_network_params.get(updater._beta_key)
        before = target.clone()
        target_updater.step()
        tau = 1.0 if updater_cls is HardUpdate else 0.5
        torch.testing.assert_close(target, (1 - tau) * before + tau * net.beta.detach())


BAD = {
    "nan_reward": lambda td: td.set(("next", "reward"), torch.full_like(td["next", "reward"], float("nan"))),
    "inf_next_obs": lambda td: td.set(("next", "observation"), torch.full_like(td["next", "observation"], float("inf"))),
    "obs_shape": lambda td: td.set("observation", torch.zeros(td.shape[0], OBS + 1)),
    "obs_dtype": lambda td: td.set("observation", torch.zeros(td.shape[0], OBS, dtype=torch.long)),
    "action_index": lambda td: td.set("action", torch.full_like(td["action"], ACT)),
    "missing_done": lambda td: td.del_(("next", "done")),
}
BAD_KEY = {
    "nan_reward": "reward", "inf_next_obs": "'next', 'observation'", "obs_shape": "observation",
    "obs_dtype": "observation", "action_index": "action", "missing_done": "done",
}


class TestRejection:
    @pytest.mark.parametrize("phase", ["init", "sequential"])
    @pytest.mark.parametrize("bad", sorted(BAD))
    def test_bad_batch_is_rejected_and_changes_nothing(self, phase, bad):
        updater, loss, net = _updater(init_samples=6)
        updater.step(_batch("categorical", n=3 if phase == "init" else 8))
        before = (copy.deepcopy(updater.state_dict()), net.beta.detach().clone())
        td = BAD[bad](_batch("categorical", n=2, seed=5))
        with pytest.raises(ValueError, match=BAD_KEY[bad]):
            updater.step(td)
        after = updater.state_dict()
        assert torch.equal(net.beta.detach(), before[1])
        for key, value in before[0].items():
            if isinstance(value, torch.Tensor):
                assert torch.equal(after[key], value), key
            else:
                assert after[key] == value, key

    def test_invalid_one_hot_is_rejected(self):
        updater, loss, net = _updater("one_hot")
        td = _batch("one_hot", n=2)
        td["action"] = torch.zeros_like(td["action"])
        with pytest.raises(ValueError, match="action"):
            updater.step(td)


class ChainEnv(gym.Env):
    """A deterministic chain: states 0..n-1 (one-hot), actions 0 = left, 1 = right.

    Stepping right from n-2 reaches the goal n-1: reward 1, terminated. Every other step: reward 0.
    Episodes start in a uniformly random non-goal state and are truncated after 20 steps.
    Q*(s, right) = gamma^(n-2-s); Q*(s, left) = gamma * Q*(max(s-1, 0), right).
    """

    def __init__(self, n: int = 5):
        self.n = n
        self.observation_space = gym.spaces.Box(0.0, 1.0, (n,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)

    def _obs(self):
        obs = np.zeros(self.n, dtype=np.float32)
        obs[self.s] = 1.0
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = int(self.np_random.integers(0, self.n - 1))
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        self.s = min(self.s + 1, self.n - 1) if action == 1 else max(self.s - 1, 0)
        goal = self.s == self.n - 1
        return self._obs(), float(goal), goal, self.t >= 20 and not goal, {}


def _q_star(n: int, gamma: float) -> torch.Tensor:
    right = torch.tensor([gamma ** (n - 2 - s) for s in range(n - 1)], dtype=torch.float64)
    left = torch.stack([gamma * right[max(s - 1, 0)] for s in range(n - 1)])
    return torch.stack([left, right], -1)


class TestLearnsChainMDP:
    @pytest.mark.parametrize("categorical", [False, True], ids=["one_hot", "categorical"])
    def test_learns_q_star_through_the_collector(self, categorical):
        torch.manual_seed(0)
        n, gamma = 5, 0.9
        env = GymWrapper(ChainEnv(n), categorical_action_encoding=categorical)
        env.set_seed(0)
        spec = env.action_spec
        # L = 4 = the number of non-goal states: full-rank features, Q* exactly representable and no
        # unexcited direction for the forgetting factor to wind up.
        net = OSELMQNet(n, 2, n - 1, seed=0)
        actor = QValueActor(net, spec=spec, in_keys=["observation"])
        loss = RNQLLoss(actor, delay_value=False)  # the paper's setting
        loss.make_value_estimator(gamma=gamma)
        # Forgetting lets the least-squares fit drop the early, not yet propagated targets.
        updater = OSELMUpdater(loss, init_samples=20, alpha=0.1, forgetting=0.98, covariance="shared", chunk_size=None)
        explore = BoltzmannModule(spec, temperature=1e3, temperature_min=1e3, decay=1.0)  # ~uniform
        collector = Collector(env, TensorDictSequential(actor, explore), frames_per_batch=1, total_frames=1500)
        for batch in collector:
            updater.step(batch)
        collector.shutdown()
        states = torch.eye(n)[: n - 1]
        with torch.no_grad():
            q = net(states.double())
        # The fit tracks its moving bootstrapped targets through a 50-row forgetting window, so it ends
        # near Q*, not at it: over exploration seeds 0-7 the largest error after 1,500 frames was
        # 0.0006-0.063 (forgetting 0.995, which tracks more slowly, 0.30-0.40; Q* is 0.66-1.0)
        torch.testing.assert_close(q, _q_star(n, gamma), rtol=0, atol=0.1)


class TestCheckpoint:
    def _pipeline(self):
        spec = OneHot(ACT)
        net = OSELMQNet(OBS, ACT, HID, seed=0)
        actor = QValueActor(net, spec=spec, in_keys=["observation"])
        loss = RNQLLoss(actor, delay_value=True)
        loss.make_value_estimator(gamma=0.9)
        target = HardUpdate(loss, value_network_update_interval=7)
        updater = OSELMUpdater(loss, init_samples=10, alpha=0.5, covariance="shared", chunk_size=None)
        explore = BoltzmannModule(spec, temperature=2.0, decay=0.99)
        policy = TensorDictSequential(actor, explore)
        return dict(net=net, loss=loss, target=target, updater=updater, explore=explore, policy=policy)

    @staticmethod
    def _run(p, steps, start):
        actions = []
        for t in range(start, start + steps):
            g = torch.Generator().manual_seed(t)
            td = TensorDict(observation=torch.rand(1, OBS, generator=g), batch_size=[1])
            td = p["policy"](td)
            td["next", "observation"] = torch.rand(1, OBS, generator=g)
            td["next", "reward"] = torch.randn(1, 1, generator=g)
            td["next", "done"] = td["next", "terminated"] = torch.rand(1, 1, generator=g) < 0.1
            p["updater"].step(td)
            p["explore"].step(1)
            p["target"].step()
            actions.append(td["action"])
        return torch.cat(actions)

    def test_resume_is_bit_identical(self):
        torch.manual_seed(0)
        a = self._pipeline()
        self._run(a, 6, 0)  # stop inside the initialisation phase
        buf = io.BytesIO()
        torch.save(
            {"loss": a["loss"].state_dict(), "updater": a["updater"].state_dict(),
             "explore": a["explore"].state_dict(), "target": a["target"].state_dict(),
             "rng": torch.get_rng_state()},
            buf,
        )
        actions_a = self._run(a, 30, 6)

        buf.seek(0)
        state = torch.load(buf, weights_only=False)
        torch.manual_seed(123)  # a different RNG stream, restored below
        b = self._pipeline()
        b["loss"].load_state_dict(state["loss"])
        b["updater"].load_state_dict(state["updater"])
        b["explore"].load_state_dict(state["explore"])
        b["target"].load_state_dict(state["target"])
        torch.set_rng_state(state["rng"])
        actions_b = self._run(b, 30, 6)

        assert torch.equal(actions_a, actions_b)
        assert torch.equal(a["net"].beta, b["net"].beta)
        assert torch.equal(a["updater"].rls.P, b["updater"].rls.P)
        assert a["explore"].temperature == b["explore"].temperature
        for (k, va), (_, vb) in zip(a["loss"].state_dict().items(), b["loss"].state_dict().items()):
            assert torch.equal(va, vb), k


class TestTrainer:
    def test_usable_as_optimization_stepper(self, tmp_path):
        from torchrl.trainers import Trainer

        torch.manual_seed(0)
        from torchrl.envs import GymEnv

        env = GymEnv("CartPole-v1")
        spec = env.action_spec
        net = OSELMQNet(4, 2, 8, seed=0)
        actor = QValueActor(net, spec=spec, in_keys=["observation"])
        loss = RNQLLoss(actor, delay_value=False)
        loss.make_value_estimator(gamma=0.9)
        updater = OSELMUpdater(loss, init_samples=5, alpha=0.1, covariance="shared", chunk_size=None)
        collector = Collector(env, TensorDictSequential(actor, BoltzmannModule(spec)),
                              frames_per_batch=1, total_frames=30)
        trainer = Trainer(collector=collector, total_frames=30, frame_skip=1, optim_steps_per_batch=1,
                          loss_module=loss, optimizer=None, optimization_stepper=updater,
                          progress_bar=False, save_trainer_file=None)
        trainer.train()
        assert updater.initialized and updater.rls.num_updates == 25


class TestBPQL:
    def test_one_sgd_step_on_half_squared_td_error(self):
        spec = Categorical(ACT)
        net = OSELMQNet(OBS, ACT, HID, seed=0, trainable_hidden=True)
        with torch.no_grad():
            net.beta.copy_(torch.randn(HID, ACT, dtype=torch.float64) * 0.1)
        loss, updater = make_bpql(QValueActor(net, spec=spec, in_keys=["observation"]), lr=0.1)
        loss.make_value_estimator(gamma=0.9)
        assert isinstance(loss, DQNLoss) and not loss.delay_value
        td = _batch("categorical", n=1)
        # reference: 0.5 * (Q_new - Q)^2 with Q_new = target (eta = 1), target held fixed
        ref = copy.deepcopy(net)
        with torch.no_grad():
            target = td["next", "reward"][0, 0] + 0.9 * ref(td["next", "observation"]).max()
        q = ref(td["observation"].double())[0, td["action"][0]]
        (0.5 * (target.double() - q) ** 2).backward()
        updater.step(td)
        for (name, p), p_ref in zip(net.named_parameters(), ref.parameters()):
            torch.testing.assert_close(p.detach(), (p_ref - 0.1 * p_ref.grad).detach(), rtol=1e-5, atol=1e-6,
                                       msg=name)


def _terminal_batch(n: int, *, seed: int = 0, actions=None) -> TensorDict:
    """Terminal transitions: the TD0 target is the reward alone, independent of beta."""
    td = _batch("categorical", n=n, seed=seed)
    if actions is not None:
        td["action"] = torch.as_tensor(actions, dtype=torch.int64).expand(n).clone()
    td["next", "done"] = torch.ones(n, 1, dtype=torch.bool)
    td["next", "terminated"] = torch.ones(n, 1, dtype=torch.bool)
    return td


class TestPerActionCovariance:
    N0, K = 6, 20

    def test_state_dict_holds_one_p_per_action(self):
        updater, _, _ = _updater(covariance="per_action")
        keys = updater.state_dict().keys()
        for a in range(ACT):
            assert f"rls.columns.{a}.P" in keys and f"rls.columns.{a}._extra_state" in keys

    @pytest.mark.parametrize("chunk_size", [1, None])
    def test_columns_equal_per_action_ridge_solution(self, chunk_size):
        updater, loss, net = _updater(
            init_samples=self.N0, alpha=0.3, covariance="per_action", chunk_size=chunk_size
        )
        updater.step(_terminal_batch(self.N0, seed=1))
        assert updater.initialized
        lam = updater.rls.lam
        assert lam > 0  # LSQI active: the ridge system below is regular even with N0 < L
        H0, T0 = updater.init_features.clone(), updater.init_targets.clone()
        data = _terminal_batch(self.K, seed=2)
        if chunk_size == 1:
            for j in range(self.K):
                updater.step(data[j : j + 1])
        else:
            updater.step(data)
        H = net.features(data["observation"]).to(torch.float64)
        r = data["next", "reward"].reshape(-1).to(torch.float64)
        a_j = data["action"]
        eye = torch.eye(HID, dtype=torch.float64)
        for a in range(ACT):
            Ha, ya = H[a_j == a], r[a_j == a]  # eta = 1 and terminal: y_j = r_j
            A = H0.T @ H0 + lam * eye + Ha.T @ Ha
            expected = torch.linalg.solve(A, H0.T @ T0[:, a] + Ha.T @ ya)
            k = cond(A)
            assert_rel_close(net.beta[:, a], expected, k, HID, what=f"beta column {a}")
            assert_rel_close(updater.rls.columns[a].P, torch.linalg.inv(A), k, HID, what=f"P of column {a}")

    def test_sample_of_one_action_leaves_the_others_unchanged(self):
        updater, loss, net = _updater(init_samples=self.N0, covariance="per_action")
        updater.step(_terminal_batch(self.N0, seed=1))
        updater.step(_batch("categorical", n=8, seed=3))
        beta0 = net.beta.detach().clone()
        P0 = [rls.P.clone() for rls in updater.rls.columns]
        td = _batch("categorical", n=3, seed=4)
        td["action"] = torch.full((3,), 2, dtype=torch.int64)
        updater.step(td)
        for a in range(ACT):
            if a == 2:
                assert not torch.equal(net.beta[:, a], beta0[:, a])
                assert not torch.equal(updater.rls.columns[a].P, P0[a])
            else:
                assert torch.equal(net.beta[:, a], beta0[:, a]), a
                assert torch.equal(updater.rls.columns[a].P, P0[a]), a

    def test_state_dict_round_trip_continues_bit_identically(self):
        a, _, net_a = _updater(init_samples=self.N0, covariance="per_action", forgetting=0.99)
        a.step(_batch("categorical", n=self.N0 + 5, seed=1))
        buf = io.BytesIO()
        torch.save({"updater": a.state_dict(), "loss": a.loss.state_dict()}, buf)
        buf.seek(0)
        state = torch.load(buf, weights_only=False)
        b, _, net_b = _updater(init_samples=self.N0, covariance="per_action", forgetting=0.99)
        b.loss.load_state_dict(state["loss"])
        b.load_state_dict(state["updater"])
        assert b.initialized
        for t in range(10):
            td = _batch("categorical", n=1 + t % 3, seed=10 + t)
            a.step(td)
            b.step(td.clone())
        assert torch.equal(net_a.beta, net_b.beta)
        for ra, rb in zip(a.rls.columns, b.rls.columns):
            assert torch.equal(ra.P, rb.P)

    def test_invalid_covariance_raises(self):
        with pytest.raises(ValueError, match="'diagonal'"):
            _updater(covariance="diagonal")

    def test_rejected_batch_changes_no_p(self):
        updater, loss, net = _updater(init_samples=self.N0, covariance="per_action")
        updater.step(_batch("categorical", n=self.N0 + 4, seed=1))
        before = copy.deepcopy(updater.state_dict())
        beta = net.beta.detach().clone()
        td = _batch("categorical", n=4, seed=5)
        td["next", "reward"][1] = float("nan")
        with pytest.raises(ValueError, match="reward"):
            updater.step(td)
        assert torch.equal(net.beta.detach(), beta)
        after = updater.state_dict()
        for key, value in before.items():
            if isinstance(value, torch.Tensor):
                assert torch.equal(after[key], value), key
            else:
                assert after[key] == value, key

    def test_metrics_follow_the_per_action_covariances(self):
        updater, _, _ = _updater(init_samples=self.N0, covariance="per_action")
        updater.step(_terminal_batch(self.N0, seed=1))
        trace0 = float(updater.rls.trace)
        metrics = updater.step(_batch("categorical", n=9, seed=3))
        assert metrics["num_updates"].item() == 9.0
        traces = [float(rls.P.diagonal().sum()) for rls in updater.rls.columns]
        assert metrics["trace_P"].item() == pytest.approx(sum(traces) / ACT)
        assert metrics["trace_P"].item() < trace0
