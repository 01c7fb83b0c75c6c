"""Reliability of the math core and of its TorchRL layer: every case of the bad-input and fault sweep
(docs/reliability.md, "Cases tried"). Short versions run by default; the 10^6-update soaks are slow."""
from __future__ import annotations

import copy
import importlib.util
import math
import pathlib
import re

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical
from torchrl.modules import QValueActor

from torchrl_rnql.testing import assert_rel_close, cond, tolerance
from torchrl_rnql import OSELM, OSELMQNet, OSELMUpdater, PerActionRLS, RecursiveLeastSquares, RNQLLoss, lsqi
from torchrl_rnql.oselm._atomic import AtomicLoadStateDict

torch.set_num_threads(1)
f64 = torch.float64
ROOT = pathlib.Path(__file__).resolve().parents[1]


def _soak_module():
    spec = importlib.util.spec_from_file_location("rls_soak", ROOT / "benchmarks" / "rls_soak.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SOAK = _soak_module()


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _same_state(a: dict, b: dict) -> bool:
    assert a.keys() == b.keys()
    return all(torch.equal(a[k], b[k]) if isinstance(a[k], torch.Tensor) else a[k] == b[k] for k in a)


def _started_rls(L=6, forgetting=1.0, seed=0, m=2):
    g = _gen(seed)
    rls = RecursiveLeastSquares(L, forgetting=forgetting)
    beta, _ = rls.initialize(torch.rand(3 * L, L, generator=g, dtype=f64), torch.rand(3 * L, m, generator=g, dtype=f64),
                             alpha=0.5)
    return rls, beta


# ============================================================================ stable forgetting
def _check_soak(r, L=50):
    assert r["crashed_at"] is None, r["crash"]
    assert r["asym"] == 0.0, r["asym"]  # max |P - P^T| / max |P|: every update symmetrises P exactly
    assert r["cholesky_ok"] and r["min_eig"] > 0
    # against the exponentially weighted batch solution, at the worst checkpoint; max_eig / min_eig
    # (over all checkpoints) bounds cond(P) = cond of the Gram matrix at each
    assert r["beta_err"] <= tolerance(r["max_eig"] / r["min_eig"], L), r
    assert r["held_back_fraction"] == 0.0  # forgetting was on at every update


def _short_soak(kind, lf, path, updates, L=50):
    """``updates`` one-row updates through the public API, then the final P and beta against the
    batch solution (benchmarks/rls_soak.py: ``Reference``; the prior is added every K calls)."""
    m = 3 if path == "per_action" else 2
    stream = SOAK.Stream(kind, L, m, seed=0)
    H0, T0 = stream.next(2 * L)
    H, Y = stream.next(updates)
    actions = torch.randint(0, m, (updates,), generator=_gen(1))
    y = Y.gather(1, actions.unsqueeze(1)).squeeze(1)
    model = PerActionRLS(m, L, forgetting=lf) if path == "per_action" else RecursiveLeastSquares(L, forgetting=lf)
    beta, lam = model.initialize(H0, T0, alpha=1.0)
    for i in range(updates):
        if path == "per_action":
            model.update_taken(beta, H[i : i + 1], actions[i : i + 1], y[i : i + 1])
        else:
            model.update(beta, H[i : i + 1], Y[i : i + 1])
    columns = list(model.columns) if path == "per_action" else [model]
    for a, rls in enumerate(columns):
        rows = (actions == a).nonzero().flatten() if path == "per_action" else torch.arange(updates)
        targets = y[rows].unsqueeze(1) if path == "per_action" else Y
        ref = SOAK.Reference(H0, T0[:, a : a + 1] if path == "per_action" else T0, lam)
        K, n = rls.prior_period, rows.numel()
        rho = K * (1 - lf) * rls.prior_precision
        ref.add(H[rows], targets, [lf] * n, [(j, math.sqrt(rho) * torch.eye(L, dtype=f64)) for j in range(K - 1, n, K)])
        b, b_ref = (beta[:, a : a + 1] if path == "per_action" else beta), ref.beta()
        P = rls.P
        assert n % K != 0  # seen between two additions of the prior
        assert torch.equal(P, P.T)  # every update symmetrises P exactly (0.5 (P + P^T))
        torch.linalg.cholesky(P)
        # P is the inverse of the weighted, regularised Gram matrix the reference solves: its cond
        assert_rel_close(b, b_ref, cond(P), L, what=f"beta column {a}")


# (data, lambda_f, covariance, updates): the old formulation crashed at update 3,839 (lambda_f = 0.99)
# and 36,269 (0.999) on Gaussian rows, and on sigmoid features its trace cap held forgetting back
# from about update 8,000 on (lambda_f = 0.999). Here forgetting is never held back.
SHORT = [("gaussian", 0.99, "shared", 10_017), ("gaussian", 0.999, "shared", 37_017),
         ("sigmoid", 0.99, "per_action", 6_007), ("sigmoid", 0.999, "shared", 10_017)]


@pytest.mark.parametrize("kind, lf, path, updates", SHORT, ids=[f"{k}-{lf}-{p}" for k, lf, p, _ in SHORT])
def test_forgetting_soak_short(kind, lf, path, updates):
    _short_soak(kind, lf, path, updates)


@pytest.mark.slow
@pytest.mark.parametrize("path", ["shared", "per_action"])
@pytest.mark.parametrize("lf", [0.999, 0.99])
@pytest.mark.parametrize("kind", ["gaussian", "sigmoid"])
def test_forgetting_soak_1e6(kind, lf, path):
    _check_soak(SOAK.soak(kind, lf, path, 1_000_000, 50), 50)


def test_oselm_tanh_forgetting_runs_past_the_old_failure_row():
    """OSELM, tanh nodes, L = 20, lambda_f = 0.98 failed at row 17,730; 18,000 rows, beta = batch."""
    n, lf = 18_000, 0.98
    g = _gen(0)
    X = torch.rand(n + 60, 3, generator=g, dtype=f64) * 2 - 1
    T = torch.sin(X @ torch.randn(3, 2, generator=g, dtype=f64)) + 0.1 * torch.randn(n + 60, 2, generator=g, dtype=f64)
    model = OSELM(3, 2, 20, activation="tanh", seed=0, forgetting=lf)
    lam = model.initialize(X[:60], T[:60], alpha=1.0)
    assert lam > 0
    for i in range(60, n + 60):
        model.partial_fit(X[i], T[i])
    P = model.P
    assert torch.equal(P, P.T)  # symmetrised exactly at every update
    torch.linalg.cholesky(P)
    H = model.hidden(X)
    ref = SOAK.Reference(H[:60], T[:60], lam)
    rls = model.rls
    K, rho = rls.prior_period, rls.prior_period * (1 - lf) * rls.prior_precision
    prior = [(j, math.sqrt(rho) * torch.eye(20, dtype=f64)) for j in range(K - 1, n, K)]
    ref.add(H[60:], T[60:], [lf] * n, prior)
    assert_rel_close(model.beta, ref.beta(), cond(P), 20, what="beta")


def test_forgetting_one_is_plain_oselm():
    """lambda_f = 1: no prior, nothing added, the batch ridge solution (the paper's OS-ELM)."""
    rls, beta = _started_rls(L=8)
    assert rls.prior_period == 0
    g = _gen(1)
    H, Y = torch.rand(500, 8, generator=g, dtype=f64), torch.rand(500, 2, generator=g, dtype=f64)
    for i in range(500):
        rls.update(beta, H[i : i + 1], Y[i : i + 1])
    assert rls.get_extra_state()["since_prior"] == 0


# ================================================================================ atomic state
def test_rls_refuses_a_bad_P_at_load_naming_the_key():
    rls, _ = _started_rls()
    before = copy.deepcopy(rls.state_dict())
    L = rls.num_features
    bad = {
        "-I": (-torch.eye(L, dtype=f64), "not positive definite"),
        "nan": (torch.full((L, L), float("nan"), dtype=f64), "NaN or inf"),
        "asymmetric": (torch.eye(L, dtype=f64) + torch.triu(torch.ones(L, L, dtype=f64), 1), "not symmetric"),
        "float32": (torch.eye(L), "dtype"),
        "shape": (torch.eye(L + 1, dtype=f64), "shape"),
    }
    for name, (P, match) in bad.items():
        state = copy.deepcopy(before)
        state["P"] = P
        with pytest.raises(ValueError, match=f"^P: .*{match}"):
            rls.load_state_dict(state)
        assert _same_state(rls.state_dict(), before), name


def test_checkpoint_of_the_trace_cap_formulation_loads():
    """A state dict saved before regularised forgetting (a trace cap) loads; the cap sets delta = L / cap."""
    rls, _ = _started_rls(L=6, forgetting=0.99)
    state = dict(rls.state_dict())
    extra = {k: v for k, v in state["_extra_state"].items() if k not in ("prior_precision", "since_prior")}
    state["_extra_state"] = {**extra, "trace_cap": 300.0}
    new = RecursiveLeastSquares(6, forgetting=0.99)
    new.load_state_dict(state)
    assert new.prior_precision == 6 / 300.0 and new.get_extra_state()["since_prior"] == 0
    assert torch.equal(new.P, rls.P)


def test_failed_loads_change_nothing():
    g = _gen(0)
    X, T = torch.rand(80, 3, generator=g, dtype=f64), torch.rand(80, 2, generator=g, dtype=f64)
    a = OSELM(3, 2, 10, seed=1, forgetting=0.99)
    a.initialize(X[:40], T[:40], alpha=0.5)
    a.partial_fit(X[40:], T[40:])
    b = OSELM(3, 2, 10, seed=2)  # forgetting 1: the checkpoint's rls entry is refused, after beta and the weights
    b.initialize(X[:40], T[:40], alpha=0.5)
    before = copy.deepcopy(b.state_dict())
    with pytest.raises(ValueError, match="forgetting"):
        b.load_state_dict(a.state_dict())
    assert _same_state(b.state_dict(), before)
    state = a.state_dict()  # an int64 beta: refused, naming the key
    c = OSELM(3, 2, 10, seed=1, forgetting=0.99)
    c_before = copy.deepcopy(c.state_dict())
    with pytest.raises(ValueError, match="^beta: expected a floating-point"):
        c.load_state_dict({**state, "beta": state["beta"].round().long()})
    assert _same_state(c.state_dict(), c_before)
    with pytest.raises(RuntimeError, match="Missing key"):  # strict: reported at the end by torch, undone here
        c.load_state_dict({k: v for k, v in state.items() if k != "rls.P"})
    assert _same_state(c.state_dict(), c_before)
    c.load_state_dict(state)
    assert torch.equal(c.beta, a.beta) and torch.equal(c.P, a.P)


def test_per_action_load_is_all_or_nothing():
    g = _gen(0)
    src = PerActionRLS(3, 5)
    src.initialize(torch.rand(20, 5, generator=g, dtype=f64), torch.rand(20, 3, generator=g, dtype=f64), alpha=0.5)
    dst = PerActionRLS(3, 5)
    before = copy.deepcopy(dst.state_dict())
    state = copy.deepcopy(src.state_dict())
    state["columns.2.P"] = -torch.eye(5, dtype=f64)  # columns 0 and 1 would load first
    with pytest.raises(ValueError, match="^columns.2.P: not positive definite"):
        dst.load_state_dict(state)
    assert _same_state(dst.state_dict(), before)


def test_atomic_load_mixin_covers_an_oselm_qnet():
    """OSELMQNet has the mixin: a failed load leaves it as it was."""
    assert issubclass(OSELMQNet, AtomicLoadStateDict)
    net = OSELMQNet(3, 2, 8, seed=0)
    before = copy.deepcopy(net.state_dict())
    state = OSELMQNet(3, 2, 8, seed=1).state_dict()
    state["hidden.bias"] = torch.zeros(9, dtype=f64)  # beta loads first, then this fails
    with pytest.raises(ValueError, match="hidden.bias: expected shape"):
        net.load_state_dict(state)
    assert _same_state(net.state_dict(), before)


def test_multi_column_update_is_all_or_nothing():
    g = _gen(0)
    rls = PerActionRLS(2, 4)
    beta, _ = rls.initialize(torch.rand(12, 4, generator=g, dtype=f64), torch.rand(12, 2, generator=g, dtype=f64),
                             alpha=0.5)
    with torch.no_grad():
        rls.columns[1].P.copy_(-torch.eye(4, dtype=f64))  # corrupted: column 1's update is refused
    before, beta0 = copy.deepcopy(rls.state_dict()), beta.clone()
    with pytest.raises(ValueError, match="not positive definite"):
        rls.update_taken(beta, torch.rand(2, 4, generator=g, dtype=f64), torch.tensor([0, 1]),
                         torch.rand(2, generator=g, dtype=f64))
    assert _same_state(rls.state_dict(), before) and torch.equal(beta, beta0)  # row 1 (column 0) undone too


def test_safety_check_is_relative():
    """1 + h^T P h = 1e-14 (P indefinite along h) used to give |beta| = 1.4e14; now refused."""
    rls, beta = _started_rls(L=4, m=1)
    h = torch.tensor([[0.5, 0.5, 0.5, 0.5]], dtype=f64)
    with torch.no_grad():
        rls.P.copy_(torch.eye(4, dtype=f64) - (2 - 1e-14) * h.T @ h)
    state, beta0 = copy.deepcopy(rls.state_dict()), beta.clone()
    with pytest.raises(ValueError, match="not positive definite along this row"):
        rls.update(beta, h, torch.ones(1, 1, dtype=f64))
    assert _same_state(rls.state_dict(), state) and torch.equal(beta, beta0)
    with pytest.raises(ValueError, match="not positive definite"):  # the chunk path too
        rls.update(beta, torch.cat([h, h]), torch.ones(2, 1, dtype=f64))
    with pytest.raises(ValueError, match="^P: not positive definite"):  # and such a P is not loadable
        RecursiveLeastSquares(4).load_state_dict(state)


# ---------------------------------------------------------------------------- the TorchRL layer
def _pipeline(**kwargs):
    spec = Categorical(3)
    net = OSELMQNet(4, 3, 8, seed=0)
    loss = RNQLLoss(QValueActor(net, spec=spec, in_keys=["observation"]), delay_value=True)
    loss.make_value_estimator(gamma=0.9)
    return OSELMUpdater(loss, alpha=0.5, **{"covariance": "shared", **kwargs}), loss  # the shared P: one "rls.P"


def _batch(n, seed=0):
    g = _gen(seed)
    return TensorDict({
        "observation": torch.rand(n, 4, generator=g), "action": torch.randint(0, 3, (n,), generator=g),
        ("next", "observation"): torch.rand(n, 4, generator=g), ("next", "reward"): torch.rand(n, 1, generator=g),
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool), ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
    }, [n])


def _updater_state(updater, loss):
    return (copy.deepcopy(updater.state_dict()), loss.value_network_params.clone().detach(),
            loss.target_value_network_params.clone().detach())


def _assert_same(updater, loss, saved):
    assert _same_state(updater.state_dict(), saved[0])
    assert (loss.value_network_params == saved[1]).all()
    assert (loss.target_value_network_params == saved[2]).all()


@pytest.mark.parametrize("covariance", ["shared", "per_action"])
@pytest.mark.parametrize("where", ["chunks", "end of phase 1"])
def test_updater_step_is_all_or_nothing(covariance, where, monkeypatch):
    updater, loss = _pipeline(init_samples=10, chunk_size=1, covariance=covariance)
    if where == "chunks":
        updater.step(_batch(10))
    saved = _updater_state(updater, loss)
    calls = []
    original = type(updater.rls).update_taken

    def fails_second_time(self, *args):
        calls.append(1)
        if len(calls) == 2:
            raise ValueError("update is numerically unsafe (injected)")
        return original(self, *args)

    monkeypatch.setattr(type(updater.rls), "update_taken", fails_second_time)
    with pytest.raises(ValueError, match="injected"):
        updater.step(_batch(3 if where == "chunks" else 12, seed=1))
    _assert_same(updater, loss, saved)
    assert updater.initialized == (where == "chunks")


def test_updater_load_is_validated_and_all_or_nothing():
    a, loss_a = _pipeline(init_samples=6)
    a.step(_batch(9))
    b, loss_b = _pipeline(init_samples=6)
    b.step(_batch(2, seed=3))
    saved = _updater_state(b, loss_b)
    good = a.state_dict()
    cases = {
        "init_count": ({**good, "init_count": torch.tensor(2)}, "init_count: 2 transitions stored"),
        "rls.P": ({**good, "rls.P": -torch.eye(8, dtype=f64)}, "rls.P: not positive definite"),
        "init_features": ({**good, "init_features": torch.full((6, 8), float("nan"), dtype=f64)}, "NaN"),
    }
    for name, (state, match) in cases.items():
        with pytest.raises(ValueError, match=match):
            b.load_state_dict(state)
        _assert_same(b, loss_b, saved)
    b.load_state_dict(good)
    assert b.initialized and b.num_updates == a.num_updates


# =================================================================================== bad input
def test_initialize_with_huge_targets_is_finite_and_right():
    g = _gen(0)
    H0, T0 = torch.randn(30, 10, generator=g, dtype=f64), torch.randn(30, 2, generator=g, dtype=f64)
    rls = RecursiveLeastSquares(10)
    beta, lam = rls.initialize(H0, T0 * 1e300, alpha=1.0)  # used to give lam = inf, beta = 0, P0 = 0
    assert math.isfinite(lam) and lam > 0
    assert abs(float(beta.norm()) - 1.0) <= 1e-10  # on the constraint, ||beta|| = alpha
    torch.linalg.cholesky(rls.P)
    gram = H0.T @ H0 + lam * torch.eye(10, dtype=f64)
    assert_rel_close(beta, torch.linalg.solve(gram, H0.T @ (T0 * 1e300)), cond(gram), 10, what="beta")


def test_lsqi_at_extreme_scales():
    g = _gen(0)
    H, T = torch.randn(30, 10, generator=g, dtype=f64), torch.randn(30, 2, generator=g, dtype=f64)
    beta, lam = lsqi(H * 1e-200, T, 1.0)  # used to give NaN
    ref, lam_ref = lsqi(H, T, 1e-200)  # the same problem in other units: beta(c H, alpha) = beta(H, c alpha) / c
    assert bool(torch.isfinite(beta).all()) and lam > 0
    assert_rel_close(beta, ref / 1e-200, cond(H.T @ H + lam_ref * torch.eye(10, dtype=f64)), 10, what="beta(c H)")
    assert lam == pytest.approx(lam_ref * 1e-200 * 1e-200, rel=1e-10)  # lam(c H) = c^2 lam(H, c alpha)
    beta, lam = lsqi(H, T, 1e-300)  # used to raise ZeroDivisionError
    assert math.isfinite(lam) and float((beta * 1e300).norm()) == pytest.approx(1.0, rel=1e-10)
    gram = H.T @ H + lam * torch.eye(10, dtype=f64)
    assert_rel_close(beta * 1e300, torch.linalg.solve(gram, H.T @ T) * 1e300, cond(gram), 10, what="beta")
    with pytest.raises(ValueError, match="alpha = 1e-300 is too small"):
        lsqi(H, T * 1e300, 1e-300)
    with pytest.raises(ValueError, match="lam\\* overflows"):
        lsqi(H * 1e200, T, 1e-300)


def test_integer_beta_is_refused():
    rls, beta = _started_rls(L=4)
    state = copy.deepcopy(rls.state_dict())
    with pytest.raises(ValueError, match="beta must be a floating-point tensor, got dtype torch.int64"):
        rls.update(torch.zeros(4, 2, dtype=torch.int64), torch.rand(1, 4, dtype=f64), torch.rand(1, 2, dtype=f64))
    pa = PerActionRLS(2, 4)
    pa.initialize(torch.rand(12, 4, dtype=f64), torch.rand(12, 2, dtype=f64), alpha=0.5)
    with pytest.raises(ValueError, match="beta must be a floating-point tensor"):
        pa.update_taken(torch.zeros(4, 2, dtype=torch.int64), torch.rand(1, 4, dtype=f64), torch.tensor([1]),
                        torch.rand(1, dtype=f64))
    assert _same_state(rls.state_dict(), state)


def test_empty_batch_is_a_clear_error():
    updater, loss = _pipeline(init_samples=4)
    saved = _updater_state(updater, loss)
    with pytest.raises(ValueError, match="empty batch"):  # used to raise "range() arg 3 must not be zero"
        updater.step(_batch(0))
    _assert_same(updater, loss, saved)


@pytest.mark.parametrize("case", ["nan reward", "inf reward", "missing reward", "nan observation",
                                  "missing next observation"])
def test_loss_refuses_bad_batches_before_writing(case):
    _, loss = _pipeline(init_samples=4)
    td = _batch(5)
    key = {"nan reward": ("next", "reward"), "inf reward": ("next", "reward"), "missing reward": ("next", "reward"),
           "nan observation": "observation", "missing next observation": ("next", "observation")}[case]
    if case.startswith("missing"):
        del td[key]
    else:
        td[key][2] = float("nan") if case.startswith("nan") else float("inf")
    with pytest.raises(ValueError, match="^" + re.escape(repr(key))):
        loss(td)
    assert "td_error" not in td.keys()
    loss(_batch(5))  # a good batch still works


def test_oselmqnet_load_is_atomic_and_checks_beta():
    from torchrl_rnql import OSELMQNet

    net = OSELMQNet(3, 2, 4, seed=0)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    bad = {**before, "beta": torch.ones(4, 2, dtype=torch.float64),
           "hidden.weight": torch.full((4, 3), float("nan"), dtype=torch.float64)}
    with pytest.raises(ValueError, match="hidden.weight: contains NaN or inf"):
        net.load_state_dict(bad)
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
    with pytest.raises(ValueError, match="beta: contains NaN or inf"):
        net.load_state_dict({**before, "beta": torch.full((4, 2), float("nan"), dtype=torch.float64)})
