"""The robust RNQL preset: FittedQUpdater refits, Gram bookkeeping, bad input, determinism, learning."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical

from torchrl_rnql.testing import assert_rel_close, cond
from torchrl_rnql import FittedQUpdater, OSELMUpdater, ScaledOSELMQNet, make_learner
from torchrl_rnql.oselm.hidden import hidden_features
from torchrl_rnql.robust import ROBUST, INPUT_SCALES

D, A = 3, 2


def learner(**options):
    options = {"num_hidden": 16, "refit_every": 10_000, **options}
    return make_learner("rnql", D, Categorical(A), preset="robust", seed=0, preset_options=options)


def batch(n, seed=0, terminated=None):
    g = torch.Generator().manual_seed(seed)
    term = torch.rand(n, 1, generator=g) < 0.2 if terminated is None else terminated
    return TensorDict({
        "observation": torch.randn(n, D, generator=g),
        "action": torch.randint(0, A, (n,), generator=g),
        ("next", "observation"): torch.randn(n, D, generator=g),
        ("next", "reward"): torch.rand(n, 1, generator=g),
        ("next", "done"): term.clone(),
        ("next", "terminated"): term,
    }, [n])


def features(up, x):
    return hidden_features(x.to(torch.float64), up.net.hidden.weight, up.net.hidden.bias, "sigmoid")


def ridge_lstsq(H, y, lam):
    """min ||H b - y||^2 + lam ||b||^2 as an ordinary least-squares problem on stacked rows."""
    L = H.shape[1]
    M = torch.cat([H, lam ** 0.5 * torch.eye(L, dtype=H.dtype)])
    return torch.linalg.lstsq(M, torch.cat([y, torch.zeros(L, dtype=H.dtype)]).unsqueeze(-1)).solution.squeeze(-1)


@pytest.mark.parametrize("sweeps", [1, 3])
def test_refit_equals_batch_least_squares_with_frozen_targets(sweeps):
    lr = learner(sweeps=sweeps, ridge=0.5)
    up = lr.updater
    data = batch(80)
    up.step(data)
    up.refit()
    H, Hn = features(up, data["observation"]), features(up, data["next", "observation"])
    act, r = data["action"], data["next", "reward"].squeeze(-1).double()
    # TorchRL's TD(0) estimator holds gamma in float32 (0.9900000095...): 0.99 itself would differ by 1e-8
    cont = float(torch.tensor(0.99)) * (~data["next", "terminated"].squeeze(-1)).double()
    beta = torch.zeros(16, A, dtype=torch.float64)
    for _ in range(sweeps):  # each sweep's targets come from the previous beta, frozen
        y = r + cont * (Hn @ beta).max(-1).values
        beta = torch.stack([ridge_lstsq(H[act == a], y[act == a], 0.5) for a in range(A)], -1)
    eye = torch.eye(16, dtype=torch.float64)
    k = max(cond(H[act == a].T @ H[act == a] + 0.5 * eye) for a in range(A))
    # each sweep's solve adds its rounding, carried into the next sweep's targets: n = 16 per sweep
    assert_rel_close(lr.net.beta, beta, k, 16 * sweeps, what="beta")
    assert up.num_refits == 1 and up.initialized


def test_a_ridge_that_grows_with_the_replay_and_polyak_averaging():
    """ridge_per_row r: the refit of ridge + r n over n rows; polyak t: t beta_refit + (1 - t) beta_before."""
    data = batch(80)
    plain, grown = learner(ridge=0.5 + 0.01 * 80), learner(ridge=0.5, ridge_per_row=0.01)
    for lr in (plain, grown):
        lr.updater.step(data)
        lr.updater.refit()
    H = features(plain.updater, data["observation"])
    k = max(cond(H.T @ H + 1.3 * torch.eye(16, dtype=torch.float64)), 1.0)
    assert_rel_close(grown.net.beta, plain.net.beta, k, 16 * 3, what="beta, ridge 0.5 + 0.01 n")
    avg = learner(polyak=0.25)
    avg.updater.step(data)
    avg.updater.refit()
    first = avg.net.beta.detach().clone().double()
    ref = learner()
    ref.updater.step(data)
    ref.updater.refit()
    assert torch.equal(first, 0.25 * ref.net.beta.detach().double())  # from beta = 0
    ref.updater.refit()
    avg.updater.refit()  # the next refit starts from the averaged beta, so compare with its own sweeps
    from torchrl_rnql.robust import fitted_q_sweeps
    up = avg.updater
    Hn = features(up, data["next", "observation"])
    cont = float(torch.tensor(0.99)) * (~data["next", "terminated"].squeeze(-1)).double()
    new, _ = fitted_q_sweeps(H, Hn, data["action"], data["next", "reward"].squeeze(-1).double(), cont, up.gram, 1.0,
                             first, 3)
    assert torch.allclose(avg.net.beta.double(), 0.25 * new + 0.75 * first, rtol=0, atol=1e-12)
    for bad, match in ((dict(polyak=0.0), "polyak"), (dict(polyak=1.5), "polyak"),
                       (dict(ridge_per_row=-1.0), "ridge_per_row"), (dict(ridge_per_row=float("inf")), "ridge_per_row")):
        with pytest.raises(ValueError, match=match):
            learner(**bad)


@pytest.mark.parametrize("big", [False, True])
def test_incremental_gram_equals_recomputed_including_a_wrapped_ring(big):
    up = learner(capacity=50).updater
    for i in range(7):  # 7 x 13 = 91 rows through a ring of 50
        up.step(batch(13, seed=i))
    if big:  # one batch larger than the ring: its newest 50 rows stay, in ring order
        data, start = batch(80, seed=99), int(up.core.counters[0, 0])
        up.step(data)
        slots = (torch.arange(start + 30, start + 80) % 50).tolist()
        assert torch.equal(up.obs[slots], data["observation"][30:].double())
    assert up.replay_size == 50
    up.core._flush(0)  # the rows stored since the last refit join the Gram matrices at the next one
    H = features(up, up.obs)
    for a in range(A):
        rows = H[up.action == a]  # sums of the same outer products in another order: cond 1, one term a row
        assert_rel_close(up.gram[a], rows.T @ rows, 1.0, len(rows), what="gram")
    assert up.gram.dtype == torch.float64
    assert torch.linalg.eigvalsh(up.gram + up.ridge * torch.eye(16, dtype=torch.float64)).min() > 0


def test_rls_between_refits_keeps_P_the_inverse_of_the_regularised_gram():
    up = learner(rls_between=True, refit_every=40).updater
    up.step(batch(40))  # refit
    for i in range(3):
        up.step(batch(5, seed=i + 1))  # RLS steps
    assert up.num_refits == 1
    up.core._flush(0)  # the Gram matrices of every stored row, as P has taken them
    eye = torch.eye(16, dtype=torch.float64)
    for a in range(A):
        G = up.gram[a] + up.ridge * eye
        assert_rel_close(up.P[a], torch.linalg.inv(G), cond(G), 16, what="P")
        assert torch.linalg.eigvalsh(up.P[a]).min() > 0


@pytest.mark.parametrize("key, value, match", [
    (("next", "reward"), torch.full((6, 1), float("nan")), "reward"),
    ("observation", torch.zeros(6, D + 1), "observation"),
    ("action", torch.full((6,), A), "action"),
])
def test_bad_input_raises_naming_it_and_changes_nothing(key, value, match):
    lr = learner(refit_every=10)
    lr.updater.step(batch(8))
    before = {k: v.clone() for k, v in lr.updater.state_dict().items()}
    beta = lr.net.beta.detach().clone()
    bad = batch(6, seed=1)
    bad.set(key, value)
    with pytest.raises(ValueError, match=match):
        lr.updater.step(bad)  # 8 + 6 would have refitted
    for k, v in lr.updater.state_dict().items():
        assert torch.equal(v, before[k]), k
    assert torch.equal(lr.net.beta, beta)


def test_empty_batch_and_bad_options_raise():
    with pytest.raises(ValueError, match="empty"):
        learner().updater.step(batch(0))
    with pytest.raises(ValueError, match="ridge"):
        learner(ridge=0.0)
    with pytest.raises(ValueError, match="preset_options"):
        learner(not_a_field=1)
    with pytest.raises(ValueError, match="preset"):
        make_learner("dqn", D, Categorical(A), preset="robust")


def test_same_seed_same_result():
    betas = []
    for _ in range(2):
        lr = learner(refit_every=30, rls_between=True)
        for i in range(4):
            lr.updater.step(batch(20, seed=i))
        betas.append(lr.net.beta.detach().clone())
    assert torch.equal(*betas) and betas[0].abs().sum() > 0


def test_preset_values_and_the_paper_default():
    lr = make_learner("rnql", 4, Categorical(2), preset="robust", preset_options={"input_scale": INPUT_SCALES["CartPole-v1"]})
    up = lr.updater
    assert isinstance(up, FittedQUpdater) and isinstance(lr.net, ScaledOSELMQNet)
    assert (lr.net.num_hidden, up.ridge, up.refit_every, up.sweeps) == (ROBUST.num_hidden, ROBUST.ridge,
                                                                      ROBUST.refit_every, ROBUST.sweeps)
    assert lr.loss.value_estimator.gamma == ROBUST.gamma
    paper = make_learner("rnql", 4, Categorical(2))
    assert isinstance(paper.updater, OSELMUpdater) and paper.net.num_hidden == 50
    assert paper.loss.value_estimator.gamma == 0.9


def test_scaled_net_folds_the_input_scale_into_the_hidden_weights():
    scale = torch.tensor([2.0, 0.5, 4.0])
    net = ScaledOSELMQNet(D, A, 8, seed=3, hidden_scale=4.0, input_scale=scale)
    from torchrl_rnql import OSELMQNet

    plain = OSELMQNet(D, A, 8, seed=3, hidden_scale=4.0)
    x = torch.randn(5, D, dtype=torch.float64)
    assert torch.allclose(net.features(x), plain.features(x / scale), atol=1e-12)
    net.reset_parameters()
    assert torch.allclose(net.features(x), plain.features(x / scale), atol=1e-12)
    with pytest.raises(ValueError, match="input_scale"):
        ScaledOSELMQNet(D, A, 8, input_scale=[1.0, 0.0, 1.0])


def test_preset_learns_cartpole_in_a_plain_torchrl_loop():
    """Seed 1003 (a tuning seed) as benchmarks/robust_cartpole.py runs it: solved (greedy mean of its 10
    evaluation episodes >= 475) after 2,000 frames, about 2 s. Also checks the benchmark is reproducible."""
    gym = pytest.importorskip("gymnasium")
    from tensordict.nn import TensorDictSequential
    from torchrl.collectors import Collector
    from torchrl.envs import GymEnv

    from torchrl_rnql import robust_exploration

    torch.manual_seed(1003)
    env = GymEnv("CartPole-v1")
    env.set_seed(1003)
    lr = make_learner("rnql", 4, env.action_spec, preset="robust", seed=1003,
                      preset_options={"input_scale": INPUT_SCALES["CartPole-v1"]})
    explore = robust_exploration(env.action_spec)
    collector = Collector(env, TensorDictSequential(lr.actor, explore), frames_per_batch=50, total_frames=2000,
                          auto_register_policy_transforms=False)
    for data in collector:
        lr.updater.step(data)
        explore.step(data.numel())
    collector.shutdown()
    genv, total = gym.make("CartPole-v1"), 0.0
    with torch.no_grad():
        for ep in range(10):
            obs, _ = genv.reset(seed=10_000 + 100 * 1003 + ep)
            done = False
            while not done:
                obs, r, term, trunc, _ = genv.step(int(lr.net(torch.as_tensor(obs, dtype=torch.float64)).argmax()))
                total, done = total + r, term or trunc
    assert total / 10 >= 475


def test_next_features_copies_the_next_rows_and_computes_the_rest():
    from torchrl_rnql.oselm.hidden import hidden_features
    from torchrl_rnql.robust import next_features

    g = torch.Generator().manual_seed(0)
    W, b = torch.randn(8, 3, generator=g, dtype=torch.float64), torch.randn(8, generator=g, dtype=torch.float64)
    obs = torch.randn(50, 3, generator=g, dtype=torch.float64)
    nxt = torch.cat([obs[1:], torch.randn(1, 3, generator=g, dtype=torch.float64)])
    nxt[[9, 30]] = torch.randn(2, 3, generator=g, dtype=torch.float64)  # two episode ends
    calls = []

    def features(x):
        calls.append(x.shape[0])
        return hidden_features(x, W, b, "sigmoid")

    Hn = next_features(features(obs), obs, nxt, features)
    assert calls == [50, 3]  # the two episode ends and the last row
    torch.testing.assert_close(Hn, hidden_features(nxt, W, b, "sigmoid"), rtol=0, atol=1e-15)


def test_a_failed_refit_undoes_the_whole_batch_rls_steps_and_ring_included(monkeypatch):
    """A Collector batch that wraps the ring, takes RLS steps and ends in a refit whose beta is not finite:
    DivergenceError (a ValueError), and the replay, the Gram matrices, P, beta and the target beta are as before."""
    import torchrl_rnql.batched_robust as module

    lr = make_learner("rnql", D, Categorical(A), preset="robust", seed=0, delay_value=True,
                      preset_options={"num_hidden": 16, "refit_every": 30, "capacity": 40, "rls_between": True})
    up, target = lr.updater, lr.loss.target_value_network_params
    up.step(batch(30))  # the first refit: RLS steps from here on
    up.step(batch(25, seed=1))  # 55 rows through a ring of 40
    before = {k: v.clone() for k, v in up.state_dict().items()}
    beta, tgt = lr.net.beta.detach().clone(), target.clone()
    real = module.fitted_q_sweeps
    monkeypatch.setattr(module, "fitted_q_sweeps", lambda *a, **k: (real(*a, **k)[0] * float("nan"), None))
    with pytest.raises(ValueError, match="non-finite beta"):
        up.step(batch(20, seed=2))  # wraps the ring again, RLS on each row, then the refit that fails
    assert all(torch.equal(v, before[k]) for k, v in up.state_dict().items())
    assert torch.equal(lr.net.beta, beta) and all(torch.equal(v, tgt.get(k)) for k, v in target.items(True, True))
