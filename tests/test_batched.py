"""N learners in one pipeline (torchrl_rnql.batched, torchrl_rnql.oselm.batched; docs/batched.md).

The key property: learner i of a batch computes what the same code computes with N = 1 and seed_i
(hidden layer, exploration generator and environment), for RNQL (shared and per-action covariance)
and BPQL; and the batched math equals the single-learner classes it batches.
"""
import pytest
import rnql_envs  # noqa: F401  (registers RNQL/*)
import torch
from tensordict import TensorDict
from torchrl.data import Categorical
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_rnql.testing import assert_rel_close, cond
from torchrl_rnql.batched import (BatchedBoltzmann, BatchedBPQLUpdater, BatchedOSELMQNet, BatchedRNQLUpdater,
                                  exploration_seed, make_batched_learner)
from torchrl_rnql.learners import make_learner
from torchrl_rnql.oselm import PerActionRLS, RandomHiddenLayer, RecursiveLeastSquares
from torchrl_rnql.oselm.batched import BatchedRandomHiddenLayer, BatchedRLS

F64 = torch.float64
SEEDS = [3, 11, 42, 7]
STEPS = 2000
CASES = [("rnql", "shared"), ("rnql", "per_action"), ("bpql", None)]


def _rand(*shape, g):
    return torch.rand(*shape, generator=g, dtype=F64)


# -- the math core ------------------------------------------------------------------------------
@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "rbf"])
def test_hidden_layers_are_the_single_layers(activation):
    seeds = [0, 5, 9]
    layers = BatchedRandomHiddenLayer(4, 12, seeds, activation=activation, scale=2.0)
    x = torch.randn(3, 6, 4, dtype=F64)
    for i, s in enumerate(seeds):
        single = RandomHiddenLayer(4, 12, activation=activation, seed=s, scale=2.0)
        assert torch.equal(layers.weight[i], single.weight) and torch.equal(layers.bias[i], single.bias)
        # not bit for bit (another summation order of the 4-term x . a): a dot product's rounding, cond 1
        assert_rel_close(layers(x)[i], single(x[i]), 1.0, 4, what="features")
        assert_rel_close(layers(x[:, 0])[i], single(x[i, 0]), 1.0, 4, what="features of one row")
    alone = BatchedRandomHiddenLayer(4, 12, seeds[1:2], activation=activation, scale=2.0)
    assert torch.equal(layers(x)[1], alone(x[1:2])[0]) and torch.equal(layers(x[:, 0])[1], alone(x[1:2, 0])[0])
    assert isinstance(BatchedRandomHiddenLayer(4, 3, [1], trainable=True).weight, torch.nn.Parameter)
    with pytest.raises(ValueError, match="x must be"):
        layers(torch.zeros(2, 4))


@pytest.mark.parametrize("covariance", ["shared", "per_action"])
def test_batched_rls_equals_separate_single_updates(covariance):
    N, L, A, g = 5, 15, 3, torch.Generator().manual_seed(1)
    H0, T0 = _rand(N, 20, L, g=g), _rand(N, 20, A, g=g)
    rls = BatchedRLS(N, L, A, covariance=covariance)
    beta, lam = rls.initialize(H0, T0, alpha=0.3)
    singles = [RecursiveLeastSquares(L) if covariance == "shared" else PerActionRLS(A, L) for _ in range(N)]
    betas = []
    for i, s in enumerate(singles):
        b0, l0 = s.initialize(H0[i], T0[i], alpha=0.3)
        betas.append(b0)
        assert torch.equal(beta[i], b0) and lam[i].item() == l0
    for _ in range(400):
        h, a, y = _rand(N, L, g=g), torch.randint(0, A, (N,), generator=g), _rand(N, g=g) * 2 - 1
        active = torch.rand(N, generator=g) < 0.7
        rls.update_taken(beta, h, a, y, active)
        for i in active.nonzero().flatten().tolist():
            singles[i].update_taken(betas[i], h[i:i + 1], a[i:i + 1], y[i:i + 1])
    for i, s in enumerate(singles):  # bit for bit: the single classes compute the batched step at N = 1
        Ps = s.P if covariance == "shared" else torch.stack([c.P for c in s.columns])
        assert torch.equal(beta[i], betas[i]) and torch.equal(rls.P[i], Ps)
        assert rls.num_updates[i].item() == s.num_updates
    assert torch.equal(rls.P, rls.P.mT)  # exactly symmetric
    # the same P, its diagonal summed in another order: a sum of 15 positive terms, cond 1
    assert_rel_close(rls.trace, torch.stack([s.trace for s in singles]), 1.0, L, what="trace")


@pytest.mark.parametrize("covariance", ["shared", "per_action"])
def test_batched_rls_frozen_learners_and_rejected_calls_change_nothing(covariance):
    N, L, A, g = 4, 8, 3, torch.Generator().manual_seed(2)
    rls = BatchedRLS(N, L, A, covariance=covariance)
    beta, _ = rls.initialize(_rand(N, 12, L, g=g), _rand(N, 12, A, g=g), alpha=1.0)
    P1, b1 = rls.P[1].clone(), beta[1].clone()
    active = torch.tensor([True, False, True, True])
    for _ in range(50):
        h = _rand(N, L, g=g)
        h[1] = float("nan")  # an inactive learner's row is not read
        rls.update_taken(beta, h, torch.randint(0, A, (N,), generator=g), _rand(N, g=g), active)
    assert torch.equal(rls.P[1], P1) and torch.equal(beta[1], b1) and rls.num_updates.tolist() == [50, 0, 50, 50]
    state, b_before = {k: v.clone() for k, v in rls.state_dict().items()}, beta.clone()
    h, a, y = _rand(N, L, g=g), torch.zeros(N, dtype=torch.int64), _rand(N, g=g)
    bad_h = h.clone()
    bad_h[2, 3] = float("inf")
    for args, err, match in [((beta, bad_h, a, y), ValueError, r"learners \[2\]"),
                             ((beta, h, a + 3, y), ValueError, r"actions must lie in \[0, 3\)"),
                             ((beta, h[:, :-1], a, y), ValueError, "h must be"),
                             ((beta, h, a.int(), y), ValueError, "actions must be an int64"),
                             ((beta[:, :, :2], h, a, y), ValueError, "beta must be"),
                             ((beta, h, a, y, torch.ones(N)), ValueError, "active must be")]:
        with pytest.raises(err, match=match):
            rls.update_taken(*args)
    fresh = BatchedRLS(N, L, A, covariance=covariance)
    fresh.initialize(_rand(2, 12, L, g=g), _rand(2, 12, A, g=g), alpha=1.0, learners=[0, 2])
    with pytest.raises(RuntimeError, match=r"learners \[1\] are not initialized"):
        fresh.update_taken(beta, h, a, y, torch.tensor([True, True, False, False]))
    bad_h0 = _rand(2, 5, L, g=g)
    bad_h0[0, 1, 2] = float("nan")
    with pytest.raises(ValueError, match="learner 3: H0"):  # learner 3's chunk is refused: nothing changes
        rls.initialize(bad_h0, _rand(2, 5, A, g=g), None, learners=[3, 1])
    for k, v in rls.state_dict().items():
        assert torch.equal(v, state[k]), k
    assert torch.equal(beta, b_before)
    for bad, match in [(dict(forgetting=0.0), r"forgetting must be in \(0, 1\]"),
                       (dict(forgetting=1.5), r"forgetting must be in \(0, 1\]"),
                       (dict(forgetting=0.99, max_trace=-1.0), "max_trace must be")]:
        with pytest.raises(ValueError, match=match):
            BatchedRLS(N, L, A, **bad)
    copy = BatchedRLS(N, L, A, covariance=covariance)
    copy.load_state_dict(rls.state_dict())
    assert torch.equal(copy.P, rls.P) and torch.equal(copy.initialized, rls.initialized)
    assert rls.double().float().P.dtype == F64


# -- exploration -------------------------------------------------------------------------------
def test_boltzmann_streams_do_not_depend_on_the_batch():
    seeds, g = [4, 8, 15], torch.Generator().manual_seed(3)
    batch = BatchedBoltzmann(seeds, temperature=[2.0, 1.0, 0.5], decay=0.99, block_size=7)
    alone = BatchedBoltzmann([8], temperature=1.0, decay=0.99, block_size=7)
    for t in range(40):
        q = torch.randn(3, 4, generator=g)
        a = batch.sample(q)
        assert a[1] == alone.sample(q[1:2])[0]
        batch.step(1, active=torch.tensor([True, t < 20, True]))
        if t < 20:
            alone.step(1)
        assert batch.temperature[1] == alone.temperature[0]
    # T_i = max(T_min, T0_i decay^t_i) exactly, with each learner's own frame count (40, 20, 40)
    assert batch.temperature.tolist() == [max(0.02, t0 * 0.99 ** t) for t0, t in ((2.0, 40), (1.0, 20), (0.5, 40))]
    # one uniform per learner and row, from generator exploration_seed(seed), in order
    gen = torch.Generator().manual_seed(exploration_seed(8))
    ref = torch.cat([torch.rand(7, generator=gen, dtype=F64) for _ in range(7)])[40:45]
    assert torch.equal(alone.uniforms(5)[0], ref)
    # a state_dict holds the generators and the unused uniforms: a copy continues identically
    copy = BatchedBoltzmann(seeds, temperature=[2.0, 1.0, 0.5], decay=0.99, block_size=7)
    copy.load_state_dict(batch.state_dict())
    q = torch.randn(3, 10, 4, generator=g)
    assert torch.equal(copy.sample(q), batch.sample(q)) and torch.equal(copy.temperature, batch.temperature)


def test_boltzmann_samples_the_softmax_and_is_greedy_when_deterministic():
    explore = BatchedBoltzmann([0, 1], temperature=[1.0, 0.25])
    q = torch.tensor([[0.0, 1.0, 2.0], [0.0, 1.0, 2.0]])
    counts = torch.stack([torch.bincount(explore.sample(q.unsqueeze(1).expand(2, 4000, 3))[i], minlength=3)
                          for i in range(2)]) / 4000
    torch.testing.assert_close(counts, explore.probabilities(q).float(), rtol=0, atol=0.03)
    td = TensorDict(action_value=q, batch_size=[2])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert explore(td)["action"].tolist() == [2, 2]
    with pytest.raises(ValueError, match="temperature"):
        BatchedBoltzmann([0, 1], temperature=[1.0, 0.01], temperature_min=0.02)


def test_boltzmann_module_is_the_batched_exploration_at_one_learner():
    """BoltzmannModule (the TorchRL module of one learner) is BatchedBoltzmann at N = 1: the same
    schedule, probabilities and samples from the same seed, for Q-values of any batch shape."""
    from torchrl.data import OneHot
    from torchrl_rnql import BoltzmannModule

    g = torch.Generator().manual_seed(5)
    single = BoltzmannModule(Categorical(4), temperature=2.0, decay=0.99, seed=8)
    batched = BatchedBoltzmann([8], temperature=2.0, decay=0.99)
    assert isinstance(single, BatchedBoltzmann)
    for t in range(30):
        q = torch.randn(3, 5, 4, generator=g)  # a [3, 5] batch of Q-values for one learner
        with set_exploration_type(ExplorationType.RANDOM):
            got = single(TensorDict(action_value=q, batch_size=[3, 5]))["action"]
        assert got.shape == (3, 5) and torch.equal(got, batched.sample(q.reshape(1, 15, 4))[0].reshape(3, 5))
        torch.testing.assert_close(single.probabilities(q), batched.probabilities(q.reshape(1, 15, 4))[0].reshape(3, 5, 4),
                                   rtol=0, atol=0)
        single.step(7)
        batched.step(7)
        assert single.temperature == float(batched.temperature[0])
    # a mask: the masked action is never drawn, in either
    masked = BoltzmannModule(OneHot(3), temperature=5.0, action_mask_key="mask", seed=1)
    td = TensorDict(action_value=torch.zeros(2000, 3), mask=torch.tensor([True, False, True]).expand(2000, 3),
                    batch_size=[2000])
    with set_exploration_type(ExplorationType.RANDOM):
        onehot = masked(td)["action"]
    assert onehot.shape == (2000, 3) and onehot[:, 1].sum() == 0 and onehot[:, 0].sum() > 800


# -- BPQL's gradients ---------------------------------------------------------------------------
@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "rbf"])
def test_bpql_step_is_the_autograd_step(activation):
    from torch.func import functional_call, grad, vmap

    N, g = 3, torch.Generator().manual_seed(4)
    net = BatchedOSELMQNet(4, 3, 10, [1, 2, 3], activation=activation, trainable_hidden=True)
    with torch.no_grad():
        net.beta.copy_(torch.randn(N, 10, 3, generator=g, dtype=F64))
    params = {k: v.detach().clone() for k, v in net.named_parameters()}
    obs, nxt = _rand(N, 4, g=g), _rand(N, 4, g=g)
    a, r, term = torch.tensor([0, 2, 1]), _rand(N, g=g), torch.tensor([False, True, False])
    upd = BatchedBPQLUpdater(net, gamma=0.9, lr=0.3)
    single = OSELMNetOf(net)

    def loss(p, o, n, a, r, t):
        q = functional_call(single, p, (o,))
        y = (r + 0.9 * (1 - t.to(F64)) * functional_call(single, p, (n,)).max()).detach()
        return 0.5 * (y - q.gather(0, a.unsqueeze(0))[0]) ** 2

    per = {"hidden.weight": params["hidden.weight"], "hidden.bias": params["hidden.bias"], "beta": params["beta"]}
    grads = vmap(grad(loss))(per, obs, nxt, a, r, term)
    upd.update(obs, a, r, nxt, term)
    for k, v in net.named_parameters():  # the same sums in another order: rounding of 10-term dot products
        assert_rel_close(v, params[k] - 0.3 * grads[k], 1.0, 10, what=k)


def OSELMNetOf(batched):
    from torchrl_rnql.modules import OSELMQNet

    h = batched.hidden
    return OSELMQNet(h.in_features, batched.num_actions, h.num_hidden, activation=h.activation,
                     trainable_hidden=True, seed=0)


# -- the pipeline: learner i of N equals the N = 1 run with seed_i ---------------------------------
def _state(learner, i):
    state = {k: v[i] for k, v in learner.net.state_dict().items()}
    if learner.algo == "rnql":
        u = learner.updater
        state.update(P=u.rls.P[i], lam=u.rls.lam[i], count=u.init_count[i], updates=u.rls.num_updates[i])
    return state


@pytest.mark.parametrize("algo, covariance", CASES)
def test_learner_i_of_a_batch_equals_the_single_run(algo, covariance, batched_run):
    batch, _, _ = batched_run(algo, SEEDS, covariance)
    if algo == "rnql":
        assert bool(batch.updater.initialized.all()) and bool((batch.updater.rls.num_updates == STEPS - 100).all())
    for i, seed in enumerate(SEEDS):
        single, _, _ = batched_run(algo, [seed], covariance)
        got, want = _state(batch, i), _state(single, 0)
        for k in want:  # bit for bit: the single run computes the batched step at N = 1
            assert torch.equal(got[k], want[k]), k
    assert not torch.equal(batch.net.beta[0], batch.net.beta[1])


@pytest.mark.parametrize("algo, covariance", CASES)
def test_the_n1_run_is_the_single_learner_pipeline(algo, covariance, batched_run, replay_into):
    """The N = 1 reference learns what make_learner's OSELMUpdater / make_bpql learn from its transitions."""
    seed = SEEDS[0]
    # TorchRL's TD(0) estimator holds gamma in float32 (0.899999976...): run the batch with that gamma
    batch, _, transitions = batched_run(algo, [seed], covariance, record=True, gamma=float(torch.tensor(0.9)))
    single = make_learner(algo, 5, Categorical(5), num_hidden=50, seed=seed, gamma=0.9, init_samples=100,
                          alpha=1.0, covariance=covariance or "shared", chunk_size=1, lr=0.1)
    replay_into(single, transitions)
    if algo == "rnql":  # the same recursive least squares, rounded in another order: P's conditioning
        assert_rel_close(single.net.beta.detach(), batch.net.beta[0], cond(batch.updater.rls.P[0]), 50, what="beta")
    else:  # 1,900 gradient steps, no system to take a condition number of: a fixed bound (measured 9e-16)
        torch.testing.assert_close(batch.net.beta[0], single.net.beta.detach(), rtol=0, atol=1e-11)
        torch.testing.assert_close(batch.net.hidden.weight[0], single.net.hidden.weight.detach(), rtol=0, atol=1e-11)


@pytest.mark.parametrize("algo, covariance", CASES)
def test_a_frozen_learner_stays_bit_identical(algo, covariance, batched_run):
    snap = {}

    def active(t, learner):
        if t == 700:  # learner 1 converged: freeze it, its env goes on stepping
            snap.update({k: v.clone() for k, v in _state(learner, 1).items()})
        return torch.tensor([True, t < 700, True])

    learner, explore, _ = batched_run(algo, SEEDS[:3], covariance, steps=1200, active_fn=active)
    for k, v in _state(learner, 1).items():
        assert torch.equal(v, snap[k]), k
    assert explore.frames.tolist() == [1200, 700, 1200]
    single, _, _ = batched_run(algo, [SEEDS[2]], covariance, steps=1200)  # the others did not notice
    assert torch.equal(learner.net.beta[2], single.net.beta[0])


def test_init_phase_is_the_lsqi_start_per_learner():
    g = torch.Generator().manual_seed(5)
    learner = make_batched_learner("rnql", 3, 2, [0, 1], num_hidden=6, init_samples=4, alpha=0.5)
    upd, net = learner.updater, learner.net
    rows = []
    for t in range(5):
        obs, nxt = _rand(2, 3, g=g), _rand(2, 3, g=g)
        a, r = torch.tensor([t % 2, 1]), _rand(2, g=g)
        active = torch.tensor([True, t != 2])  # learner 1 sees one transition fewer
        rows.append((obs, a, r, active))
        out = upd.update(obs, a, r, nxt, torch.zeros(2, dtype=torch.bool), active)
        assert out["initialized"].tolist() == [t >= 3, t >= 4]
    for i in range(2):
        seen = [(o[i], a[i], r[i]) for o, a, r, act in rows if act[i]][:4]
        H0 = torch.stack([net.hidden(o.expand(2, 3))[i] for o, _, _ in seen])
        T0 = torch.zeros(4, 2, dtype=F64)
        for j, (_, a, r) in enumerate(seen):
            T0[j, a] = r
        rls = PerActionRLS(2, 6)
        beta0, lam = rls.initialize(H0, T0, alpha=0.5)
        if i == 1:
            assert torch.equal(net.beta[1].detach(), beta0)  # bit for bit
            assert upd.rls.lam[1].item() == lam


def test_updater_validates_before_writing():
    learner = make_batched_learner("rnql", 3, 2, [0, 1], num_hidden=6, init_samples=4)
    upd = learner.updater
    ok = dict(observation=torch.zeros(2, 3), action=torch.tensor([0, 1]), reward=torch.ones(2),
              next_observation=torch.zeros(2, 3), terminated=torch.zeros(2, dtype=torch.bool))
    for change, match in [(dict(observation=torch.full((2, 3), float("nan"))), "NaN or inf"),
                          (dict(action=torch.tensor([0, 2])), r"\[0, 2\)"),
                          (dict(action=torch.tensor([-1, 0])), r"\[0, 2\)"),
                          (dict(reward=torch.ones(3)), "reward must have shape"),
                          (dict(observation=torch.zeros(2, 4)), "observation must be")]:
        with pytest.raises(ValueError, match=match):
            upd.update(**{**ok, **change})
    assert upd.init_count.tolist() == [0, 0]
    upd.update(**{**ok, "observation": torch.tensor([[0.0] * 3, [float("nan")] * 3])},
               active=torch.tensor([True, False]))  # an inactive learner's row is not read
    assert upd.init_count.tolist() == [1, 0]
    with pytest.raises(ValueError, match="trainable_hidden=True"):
        BatchedBPQLUpdater(learner.net)
    with pytest.raises(ValueError, match="trainable_hidden=False"):
        BatchedRNQLUpdater(BatchedOSELMQNet(3, 2, 6, [0], trainable_hidden=True))
    with pytest.raises(ValueError, match="algo must be"):
        make_batched_learner("sarsa", 3, 2, [0])


def test_learner_export_is_an_oselm_qnet():
    learner = make_batched_learner("bpql", 5, 5, [0, 1], num_hidden=8)
    with torch.no_grad():
        learner.net.beta.normal_()
        learner.net.hidden.weight.add_(0.1)
    x = torch.rand(2, 5, dtype=F64)
    single = learner.net.learner(1)
    assert_rel_close(single(x[1]), learner.net(x)[1], 1.0, 8, what="Q")  # 8-term dot products, another order


# -- the features memo: h(s') of the update serves the policy's next call ---------------------------
def test_remembered_features_are_used_once_and_only_for_the_same_unchanged_tensor():
    net = BatchedOSELMQNet(5, 3, 16, seeds=[0, 1])
    net.beta.data.normal_(generator=torch.Generator().manual_seed(0))
    x = torch.rand(2, 5)
    H = net.hidden(x)
    net.remember_features(x, torch.zeros_like(H))  # a sentinel: a hit returns it
    assert torch.equal(net.features(x), torch.zeros_like(H))
    assert torch.equal(net.features(x), H)  # used once
    net.remember_features(x, torch.zeros_like(H))
    assert torch.equal(net.features(x.clone()), H)  # another tensor: computed
    assert torch.equal(net.features(x), H)  # and the memo is gone
    net.remember_features(x, torch.zeros_like(H))
    x.add_(1.0)  # changed in place: computed from the new values
    assert torch.equal(net.features(x), net.hidden(x))
    net.remember_features(x, torch.zeros_like(H))
    net.load_state_dict(BatchedOSELMQNet(5, 3, 16, seeds=[7, 8]).state_dict())  # new hidden weights
    assert torch.equal(net(x), BatchedOSELMQNet(5, 3, 16, seeds=[7, 8])(x))
    bp = BatchedOSELMQNet(5, 3, 16, seeds=[0, 1], trainable_hidden=True)
    bp.remember_features(x, torch.zeros_like(H))  # BPQL trains its hidden layer: no memo
    assert torch.equal(bp.features(x), bp.hidden(x))


@pytest.mark.parametrize("algo", ["rnql", "bpql"])
def test_train_batch_learns_the_same_with_and_without_the_memo(tmp_path, monkeypatch, algo):
    from torchrl_rnql.experiments.batched_training import train_batch
    from torchrl_rnql.experiments.config import make_config

    cfgs = [make_config(algo=algo, seed=s, num_hidden=16, init_samples=30, max_train_steps=600, check_every=200,
                        success_steps=150, progress=False, tensorboard=False) for s in (2, 3, 4)]
    hits = []
    features = BatchedOSELMQNet.features

    def counting(self, observation):
        hits.append(self._memo is not None and self._memo[0] is observation)
        return features(self, observation)

    monkeypatch.setattr(BatchedOSELMQNet, "features", counting)
    with_memo = train_batch(cfgs, tmp_path / "memo")
    monkeypatch.setattr(BatchedOSELMQNet, "remember_features", lambda self, observation, H: None)
    without = train_batch(cfgs, tmp_path / "plain")
    for a, b in zip(with_memo, without):
        assert torch.equal(a.net.beta, b.net.beta) and (a.train_steps, a.converged) == (b.train_steps, b.converged)
    assert (sum(hits[:600]) > 300) == (algo == "rnql")  # RNQL's policy mostly reuses the update's h(s')


@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "rbf"])
@pytest.mark.parametrize("n, L", [(1, 16), (3, 50), (20, 50), (64, 128)])
def test_stacked_features_equal_the_features_alone(activation, n, L):
    """What the memo relies on: the updater's h([s, s']) gives h(s') (and h(s)) bit for bit."""
    from torchrl_rnql.oselm.batched import batched_hidden_features

    net, g = BatchedOSELMQNet(5, 5, L, list(range(n)), activation=activation), torch.Generator().manual_seed(n)
    W, b = net.hidden.weight, net.hidden.bias
    for _ in range(5):
        s, s_next = torch.rand(n, 5, generator=g), torch.rand(n, 5, generator=g)
        both = batched_hidden_features(torch.stack([s, s_next], 1), W, b, activation)
        assert torch.equal(both[:, 1], batched_hidden_features(s_next, W, b, activation))
        assert torch.equal(both[:, 0], batched_hidden_features(s, W, b, activation))


@pytest.mark.parametrize("covariance", ["shared", "per_action"])
def test_an_unsafe_update_names_its_learner_and_changes_nothing(covariance):
    """1 + h^T P h <= 0 (or not finite) for one learner: refused, naming it, with every state unchanged."""
    N, L, A, g = 3, 6, 2, torch.Generator().manual_seed(4)
    rls = BatchedRLS(N, L, A, covariance=covariance)
    beta, _ = rls.initialize(_rand(N, 10, L, g=g), _rand(N, 10, A, g=g), alpha=1.0)
    with torch.no_grad():
        rls.P[1] = -10.0 * torch.eye(L, dtype=F64)  # indefinite: d = 1 - 10 |h|^2 < 0
    h, a, y = torch.ones(N, L, dtype=F64), torch.zeros(N, dtype=torch.int64), _rand(N, g=g)
    for bad in (None, float("nan")):
        if bad is not None:  # a NaN d: refused too
            with torch.no_grad():
                rls.P[1] = float("nan")
        state, b_before = {k: v.clone() for k, v in rls.state_dict().items()}, beta.clone()
        with pytest.raises(ValueError, match=r"numerically unsafe .* learners \[1\]; nothing changed"):
            rls.update_taken(beta, h, a, y)
        for k, v in rls.state_dict().items():
            torch.testing.assert_close(v, state[k], rtol=0, atol=0, equal_nan=True, msg=k)
        assert torch.equal(beta, b_before)
