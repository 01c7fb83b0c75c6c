"""Regularised forgetting in the batched learners (BatchedRLS(forgetting < 1); docs/batched.md, "Forgetting").

Learner n of a batch computes what RecursiveLeastSquares / PerActionRLS with the same forgetting
computes from the same rows (within rounding; the prior steps fall on the same calls), and what the
same batched code computes for it alone (N = 1), bit for bit.
"""
import pytest
import rnql_envs  # noqa: F401  (registers RNQL/*)
import torch
from torchrl.data import Categorical

from torchrl_rnql.testing import assert_rel_close, cond, tolerance
from torchrl_rnql.learners import make_learner
from torchrl_rnql.oselm import PerActionRLS, RecursiveLeastSquares
from torchrl_rnql.oselm.batched import BatchedRLS

F64 = torch.float64
COVARIANCES = ["shared", "per_action"]


def _rand(*shape, g):
    return torch.rand(*shape, generator=g, dtype=F64)


def _single_state(s, covariance):
    """``(P, since_prior, num_updates, delta)`` of a single-learner class, in BatchedRLS's layout."""
    if covariance == "shared":
        return s.P, s._since_prior, s.num_updates, s.prior_precision
    return (torch.stack([c.P for c in s.columns]), [c._since_prior for c in s.columns], s.num_updates,
            s.columns[0].prior_precision)


def _pair(covariance, forgetting, N=3, L=8, A=3, seed=1, max_trace=None):
    """A BatchedRLS and N single-learner classes started from the same chunks."""
    g = torch.Generator().manual_seed(seed)
    H0, T0 = _rand(N, 20, L, g=g), _rand(N, 20, A, g=g)
    rls = BatchedRLS(N, L, A, covariance=covariance, forgetting=forgetting, max_trace=max_trace)
    beta, lam = rls.initialize(H0, T0, alpha=0.3)
    opts = dict(forgetting=forgetting, max_trace=max_trace)
    singles = [RecursiveLeastSquares(L, **opts) if covariance == "shared" else PerActionRLS(A, L, **opts)
               for _ in range(N)]
    betas = [s.initialize(H0[i], T0[i], alpha=0.3)[0] for i, s in enumerate(singles)]
    return rls, beta, singles, betas, g


# -- the math core -------------------------------------------------------------------------------
@pytest.mark.parametrize("covariance", COVARIANCES)
@pytest.mark.parametrize("forgetting", [0.8, 0.99, 0.999])
def test_batched_rls_with_forgetting_equals_the_single_classes(covariance, forgetting):
    N, L, A, calls = 3, 8, 3, 600
    rls, beta, singles, betas, g = _pair(covariance, forgetting, N, L, A)
    K = min(L, int(1 / (1 - forgetting) + 1e-9))
    first = singles[0] if covariance == "shared" else singles[0].columns[0]
    assert rls.prior_period == K == first.prior_period
    for i, s in enumerate(singles):
        assert rls.delta[i].item() == _single_state(s, covariance)[3] > 0
    priors, calls_per_p = 0, torch.zeros(rls.since_prior.shape, dtype=torch.int64)
    for t in range(calls):
        h, a, y = _rand(N, L, g=g), torch.randint(0, A, (N,), generator=g), _rand(N, g=g) * 2 - 1
        active = torch.rand(N, generator=g) < 0.7
        before = rls.since_prior.clone()
        rls.update_taken(beta, h, a, y, None if t % 5 == 0 else active)
        for i in (range(N) if t % 5 == 0 else active.nonzero().flatten().tolist()):
            singles[i].update_taken(betas[i], h[i:i + 1], a[i:i + 1], y[i:i + 1])
            calls_per_p[(i,) if covariance == "shared" else (i, int(a[i]))] += 1
        for i, s in enumerate(singles):  # the prior steps fall on the same calls
            assert rls.since_prior[i].tolist() == _single_state(s, covariance)[1], (t, i)
        priors += int(((rls.since_prior == 0) & (before == K - 1)).sum())
    assert priors == int((calls_per_p // K).sum()) > 3 * N * A  # on every K-th call of each covariance
    for i, s in enumerate(singles):
        P, _, updates, _ = _single_state(s, covariance)
        assert torch.equal(beta[i], betas[i]) and torch.equal(rls.P[i], P)  # the single classes are N = 1 views
        assert rls.num_updates[i].item() == updates
    assert torch.equal(rls.P, rls.P.mT)


@pytest.mark.parametrize("covariance", COVARIANCES)
def test_learner_n_does_not_depend_on_the_batch(covariance):
    N, L, A, g = 4, 8, 3, torch.Generator().manual_seed(2)
    H0, T0 = _rand(N, 30, L, g=g), _rand(N, 30, A, g=g)
    rls, one = (BatchedRLS(n, L, A, covariance=covariance, forgetting=0.9) for n in (N, 1))
    beta, _ = rls.initialize(H0, T0, alpha=0.3)
    beta1, _ = one.initialize(H0[1:2], T0[1:2], alpha=0.3)
    for t in range(300):
        h, a, y = _rand(N, L, g=g), torch.randint(0, A, (N,), generator=g), _rand(N, g=g) * 2 - 1
        active = torch.rand(N, generator=g) < 0.5
        active[1] = True  # learner 1 learns at every call, alone or with some of the others
        rls.update_taken(beta, h, a, y, active)
        one.update_taken(beta1, h[1:2], a[1:2], y[1:2])
    assert torch.equal(beta[1], beta1[0]) and torch.equal(rls.P[1], one.P[0])
    assert torch.equal(rls.since_prior[1], one.since_prior[0])


@pytest.mark.parametrize("covariance", COVARIANCES)
def test_p_stays_symmetric_and_positive_definite(covariance):
    """Rows in a 2-D subspace: plain forgetting would wind P up in the other 6 directions; the prior bounds it."""
    N, L, A, g = 2, 8, 2, torch.Generator().manual_seed(3)
    rls = BatchedRLS(N, L, A, covariance=covariance, forgetting=0.9, max_trace=50.0)
    beta, _ = rls.initialize(_rand(N, 20, L, g=g), _rand(N, 20, A, g=g), alpha=0.5)
    basis = _rand(N, 2, L, g=g)
    for _ in range(2000):
        h = (_rand(N, 2, 1, g=g) * basis).sum(1)
        rls.update_taken(beta, h, torch.randint(0, A, (N,), generator=g), _rand(N, g=g))
        assert torch.equal(rls.P, rls.P.mT)
    assert rls.P.dtype == F64 and bool((torch.linalg.cholesky_ex(rls.P)[1] == 0).all())
    # an unexcited direction settles near max_trace / L (docs/oselm.md): bounded, not 0.9^-2000
    assert float(rls.P.diagonal(dim1=-2, dim2=-1).max()) < 50.0
    assert bool(torch.isfinite(beta).all())


@pytest.mark.parametrize("covariance", COVARIANCES)
def test_rejected_calls_change_nothing(covariance):
    N, L, A = 3, 8, 3
    rls, beta, _, _, g = _pair(covariance, 0.99, N, L, A, seed=4)
    for _ in range(13):  # part-way through a period
        rls.update_taken(beta, _rand(N, L, g=g), torch.randint(0, A, (N,), generator=g), _rand(N, g=g))

    def snapshot():
        return {k: v.clone() for k, v in rls.state_dict().items()}, beta.clone()

    h, a, y = _rand(N, L, g=g), torch.tensor([0, 1, 2]), _rand(N, g=g)
    bad_h = h.clone()
    bad_h[1, 2] = float("nan")
    state, b0 = snapshot()
    for args, match in [((beta, bad_h, a, y), r"learners \[1\]"), ((beta, h, a + 1, y), r"actions must lie")]:
        with pytest.raises(ValueError, match=match):
            rls.update_taken(*args)
        after, b1 = snapshot()
        assert all(torch.equal(after[k], state[k]) for k in state) and torch.equal(b1, b0)
    # a prior step that cannot be taken: learner 2's P made indefinite off h's support, its prior step due
    with torch.no_grad():
        if covariance == "shared":
            rls.P[2, -1, -1] = -1e-3
            rls.since_prior[2] = rls.prior_period - 1
        else:
            rls.P[2, 2, -1, -1] = -1e-3
            rls.since_prior[2, 2] = rls.prior_period - 1
    h[2, -1] = 0.0
    state, b0 = snapshot()
    with pytest.raises(ValueError, match=r"adding the prior's information\) for learners \[2\]; nothing changed"):
        rls.update_taken(beta, h, a, y)
    after, b1 = snapshot()
    assert all(torch.equal(after[k], state[k]) for k in state) and torch.equal(b1, b0)  # counters included
    rls.update_taken(beta, h, a, y, torch.tensor([True, True, False]))  # the others still learn
    assert rls.num_updates.tolist() == [14, 14, 13]


@pytest.mark.parametrize("covariance", COVARIANCES)
def test_state_dict_keeps_the_forgetting_state(covariance):
    N, L, A = 3, 8, 3
    rls, beta, _, _, g = _pair(covariance, 0.99, N, L, A, seed=5, max_trace=30.0)
    for t in range(11):
        rls.update_taken(beta, _rand(N, L, g=g), torch.randint(0, A, (N,), generator=g), _rand(N, g=g),
                         torch.tensor([True, t % 2 == 0, True]))
    state = rls.state_dict()
    assert {"delta", "since_prior"} <= set(state) and bool((state["since_prior"] > 0).any())
    torch.testing.assert_close(state["delta"], torch.full((N,), L / 30.0, dtype=F64), rtol=0, atol=0)
    copy = BatchedRLS(N, L, A, covariance=covariance, forgetting=0.99, max_trace=30.0)
    copy.load_state_dict(state)
    for k, v in state.items():
        assert torch.equal(getattr(copy, k), v), k
    assert copy.double().float().delta.dtype == F64
    beta2 = beta.clone()  # the copy goes on as the original does
    for _ in range(20):
        h, a, y = _rand(N, L, g=g), torch.randint(0, A, (N,), generator=g), _rand(N, g=g)
        rls.update_taken(beta, h, a, y)
        copy.update_taken(beta2, h, a, y)
    assert torch.equal(beta, beta2) and torch.equal(copy.P, rls.P) and torch.equal(copy.since_prior, rls.since_prior)
    bad = dict(state, since_prior=state["since_prior"] + rls.prior_period)  # e.g. another forgetting's counts
    with pytest.raises(ValueError, match="since_prior"):
        copy.load_state_dict(bad)
    with pytest.raises(ValueError, match="delta"):
        copy.load_state_dict(dict(state, delta=-state["delta"]))


# -- the pipeline: learner i of N equals its N = 1 run, which equals the single learner -------------
SEEDS, STEPS, FORGETTING = [3, 11, 42], 2000, 0.999


def _run(batched_run, seeds, covariance, record=False, gamma=0.9):
    """The ``batched_run`` fixture's single-run loop of N learners (conftest.py), with forgetting."""
    learner, _, transitions = batched_run("rnql", seeds, covariance, steps=STEPS, record=record, gamma=gamma,
                                          forgetting=FORGETTING)
    return learner, transitions


@pytest.mark.parametrize("covariance", COVARIANCES)
def test_learner_i_with_forgetting_equals_its_single_run(covariance, batched_run, replay_into):
    # TorchRL's TD(0) estimator holds gamma in float32 (0.899999976...): run the batch with that gamma
    gamma = float(torch.tensor(0.9))
    batch, _ = _run(batched_run, SEEDS, covariance, gamma=gamma)
    rls = batch.updater.rls
    assert rls.prior_period == 50 and bool((rls.num_updates == STEPS - 100).all())  # about 38 prior steps each
    i, seed = 1, SEEDS[1]
    alone, transitions = _run(batched_run, [seed], covariance, record=True, gamma=gamma)
    assert torch.equal(batch.net.beta[i], alone.net.beta[0])  # bit for bit
    for name in ("P", "delta", "since_prior", "num_updates"):
        assert torch.equal(getattr(rls, name)[i], getattr(alone.updater.rls, name)[0]), name
    assert not torch.equal(batch.net.beta[0], batch.net.beta[1])
    # the N = 1 run learns what make_learner's OSELMUpdater with the same forgetting learns from its transitions
    single = make_learner("rnql", 5, Categorical(5), num_hidden=50, seed=seed, gamma=0.9, init_samples=100,
                          alpha=1.0, covariance=covariance, chunk_size=1, forgetting=FORGETTING)
    replay_into(single, transitions)
    P, since, updates, delta = _single_state(single.updater.rls, covariance)
    one = alone.updater.rls
    k = cond(one.P[0])  # cond of the weighted, regularised Gram matrix both solve
    assert_rel_close(alone.net.beta[0], single.net.beta, k, 50, what="beta")
    assert_rel_close(one.P[0], P, k, 50, what="P")
    assert one.since_prior[0].tolist() == since and one.num_updates[0].item() == updates
    # delta = L / (1e4 trace(P0)): P0 = (H0^T H0 + lam I)^-1 of the same LSQI start, rounded in another
    # order; trace(P0), a sum of positive terms, is as accurate as P0
    H0 = alone.updater.init_features[0]
    k0 = cond(H0.T @ H0 + float(one.lam[0].min()) * torch.eye(H0.shape[1], dtype=F64))
    assert abs(one.delta[0].item() / delta - 1) <= tolerance(k0, 50), (one.delta[0].item(), delta)
