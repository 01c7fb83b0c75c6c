"""The math core: LSQI (eq. 13, spec §2), recursive least squares (eq. 15-16, spec §3), OSELM."""
import copy
import io

import pytest
import torch

from torchrl_rnql.testing import assert_rel_close, cond, tolerance
from torchrl_rnql import OSELM, RandomHiddenLayer, RecursiveLeastSquares, lsqi, secular_equation

torch.set_num_threads(1)
f64 = torch.float64


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _problem(n, L, m=3, seed=0, rank=None):
    g = _gen(seed)
    H = torch.randn(n, L, generator=g, dtype=f64)
    if rank is not None:
        H = torch.randn(n, rank, generator=g, dtype=f64) @ torch.randn(rank, L, generator=g, dtype=f64)
    T = torch.randn(n, m, generator=g, dtype=f64)
    return H, T


def _ridge(H, T, lam):
    return torch.linalg.solve(_gram(H, lam), H.T @ T)


def _gram(H, lam=0.0):
    """H^T H + lam I: the matrix of the (regularised) least-squares problem."""
    return H.T @ H + lam * torch.eye(H.shape[1], dtype=f64)


def _resolved_cond(H):
    """cond of H^T H on the row space of H that it resolves (s_i > sqrt(L eps) s_1, as _null_projector)."""
    s = torch.linalg.svdvals(H)
    s = s[s > (H.shape[1] * torch.finfo(f64).eps) ** 0.5 * s[0]]
    return float((s[0] / s[-1]) ** 2)


# ------------------------------------------------------------------------------------- LSQI
class TestLSQI:
    def test_inactive_constraint_is_the_pinv_solution(self):
        H, T = _problem(60, 10)
        ref = torch.linalg.pinv(H) @ T
        beta, lam = lsqi(H, T, alpha=10 * float(ref.norm()))
        assert lam == 0.0
        assert_rel_close(beta, ref, cond(_gram(H)), H.shape[1], what="beta")

    @pytest.mark.parametrize("n, L", [(60, 10), (10, 40)])
    def test_active_constraint_hits_the_bound_and_is_ridge(self, n, L):
        H, T = _problem(n, L)
        unconstrained = float((torch.linalg.pinv(H) @ T).norm())
        alpha = 0.3 * unconstrained
        beta, lam = lsqi(H, T, alpha)
        assert lam > 0
        assert abs(float(beta.norm()) - alpha) <= 1e-8 * alpha
        assert_rel_close(beta, _ridge(H, T, lam), cond(_gram(H, lam)), L, what="beta")

    def test_fewer_rows_than_columns_inactive_is_minimum_norm(self):
        H, T = _problem(8, 30)
        ref = torch.linalg.pinv(H) @ T
        beta, lam = lsqi(H, T, alpha=1e6)
        assert lam == 0.0
        k = cond(H @ H.T)  # the minimum-norm solution solves H H^T y = T
        assert_rel_close(beta, ref, k, H.shape[0], what="beta")
        assert_rel_close(H @ beta, T, k, H.shape[0], what="H beta = T")  # interpolates

    def test_rank_deficient(self):
        H, T = _problem(50, 20, rank=5)
        ref = torch.linalg.pinv(H, rtol=1e-10) @ T
        beta, lam = lsqi(H, T, alpha=1e6)
        assert lam == 0.0
        assert_rel_close(beta, ref, _resolved_cond(H), 20, what="beta (pinv, rank 5)")
        alpha = 0.1 * float(ref.norm())
        beta, lam = lsqi(H, T, alpha)
        assert abs(float(beta.norm()) - alpha) <= 1e-8 * alpha
        assert_rel_close(beta, _ridge(H, T, lam), cond(_gram(H, lam)), 20, what="beta (ridge)")

    def test_secular_equation_is_the_norm_of_the_ridge_solution(self):
        H, T = _problem(30, 12)
        U, s, Vh = torch.linalg.svd(H, full_matrices=False)
        c = (s.unsqueeze(1) * (U.T @ T)).pow(2).sum(1)
        for lam in (0.0, 0.5, 7.0):
            ref = _ridge(H, T, lam).norm() ** 2
            assert_rel_close(torch.tensor(secular_equation(lam, s, c), dtype=f64), ref, cond(_gram(H, lam)), 12,
                             what=f"||beta(lam = {lam})||^2")

    @pytest.mark.parametrize("alpha", [0.0, -1.0, float("nan"), float("inf")])
    def test_bad_alpha_is_an_error(self, alpha):
        H, T = _problem(20, 5)
        with pytest.raises(ValueError, match="alpha"):
            lsqi(H, T, alpha)

    def test_vector_target_and_tiny_alpha_terminate(self):
        H, T = _problem(40, 10)
        beta, lam = lsqi(H, T[:, 0], 1e-9)
        assert beta.shape == (10,)
        assert abs(float(beta.norm()) - 1e-9) <= 1e-8 * 1e-9

    def test_nan_input_is_named(self):
        H, T = _problem(20, 5)
        H[3, 1] = float("nan")
        with pytest.raises(ValueError, match=r"H contains NaN"):
            lsqi(H, T, 1.0)


# ---------------------------------------------------------------------- hidden layer
@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "rbf"])
def test_hidden_layer_formulas(activation):
    layer = RandomHiddenLayer(4, 7, activation=activation, seed=3)
    x = torch.rand(5, 4, generator=_gen(1), dtype=f64)
    a, b = layer.weight, layer.bias
    if activation == "rbf":
        ref = torch.stack([torch.exp(-b * ((xi - a) ** 2).sum(1)) for xi in x])
        assert bool((b >= 0).all()) and bool((b <= 1).all())
    else:
        z = x @ a.T + b
        ref = torch.sigmoid(z) if activation == "sigmoid" else torch.tanh(z)
        assert bool((b >= -1).all()) and bool((b <= 1).all())
    assert bool((a.abs() <= 1).all())
    torch.testing.assert_close(layer(x), ref)
    assert [n for n, _ in layer.named_parameters()] == []  # fixed weights are buffers
    same = RandomHiddenLayer(4, 7, activation=activation, seed=3)
    assert torch.equal(same.weight, layer.weight) and torch.equal(same.bias, layer.bias)
    trainable = RandomHiddenLayer(4, 7, activation=activation, seed=3, trainable=True)
    assert {n for n, _ in trainable.named_parameters()} == {"weight", "bias"}


@pytest.mark.parametrize("activation", ["sigmoid", "rbf"])
@pytest.mark.parametrize("trainable", [False, True])
def test_hidden_layer_reset_parameters_redraws_from_the_seed(activation, trainable):
    layer = RandomHiddenLayer(4, 7, activation=activation, seed=3, trainable=trainable, scale=2.0,
                              dtype=torch.float32)
    ref = RandomHiddenLayer(4, 7, activation=activation, seed=3, trainable=trainable, scale=2.0,
                            dtype=torch.float32)
    weight, bias = layer.weight, layer.bias
    with torch.no_grad():
        weight.mul_(-3.0)
        bias.add_(5.0)
    layer.reset_parameters()
    assert torch.equal(layer.weight, ref.weight) and torch.equal(layer.bias, ref.bias)
    assert layer.weight is weight and layer.bias is bias  # written in place
    assert layer.weight.dtype == torch.float32


def test_hidden_layer_reset_parameters_without_seed_is_a_fresh_draw():
    torch.manual_seed(0)
    layer = RandomHiddenLayer(4, 7)
    before = layer.weight.clone()
    layer.reset_parameters()
    assert not torch.equal(layer.weight, before)
    torch.manual_seed(1)
    a = RandomHiddenLayer(4, 7).weight.clone()
    torch.manual_seed(1)
    b = RandomHiddenLayer(4, 7)
    b.reset_parameters()  # draws its own seed from the global RNG, as the constructor does
    assert not torch.equal(a, b.weight)


def test_hidden_layer_rejects_bad_options():
    with pytest.raises(ValueError, match="activation"):
        RandomHiddenLayer(3, 5, activation="relu")
    with pytest.raises(ValueError, match="num_hidden"):
        RandomHiddenLayer(3, 0)


# ------------------------------------------------------------ recursive = batch
def _stream(n, d=3, m=2, seed=0):
    g = _gen(seed)
    X = torch.rand(n, d, generator=g, dtype=f64) * 2 - 1
    W = torch.randn(d, m, generator=g, dtype=f64)
    T = torch.sin(X @ W) + 0.1 * torch.randn(n, m, generator=g, dtype=f64)
    return X, T


@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "rbf"])
@pytest.mark.parametrize("alpha", [None, 0.5])
def test_recursive_equals_batch(activation, alpha):
    L, n0 = 20, 60
    X, T = _stream(n0 + 1000)
    model = OSELM(3, 2, L, activation=activation, seed=1)
    lam = model.initialize(X[:n0], T[:n0], alpha=alpha)
    if alpha is not None:
        assert lam > 0, "alpha must make the constraint active for this test to mean anything"
    for i in range(n0, n0 + 1000):
        model.partial_fit(X[i], T[i])
    H = model.hidden(X)
    # beta is the batch ridge solution, and P the inverse of the regularised Gram matrix, of every row
    # seen: both within the rounding the Gram matrix's conditioning allows (torchrl_rnql.testing; P
    # measured 0.16-0.9 cond * eps over these cases)
    gram = _gram(H, lam)
    k = cond(gram)
    assert_rel_close(model.beta, _ridge(H, T, lam), k, L, what="beta")
    assert_rel_close(model.P, torch.linalg.inv(gram), k, L, what="P")


def test_lsqi_start_works_with_fewer_rows_than_nodes():
    X, T = _stream(300)
    model = OSELM(3, 2, 50, activation="tanh", seed=2)
    lam = model.initialize(X[:10], T[:10], alpha=0.2)
    assert lam > 0
    torch.linalg.cholesky(model.P)
    for i in range(10, 300):
        model.partial_fit(X[i], T[i])
    H = model.hidden(X)
    assert_rel_close(model.beta, _ridge(H, T, lam), cond(_gram(H, lam)), 50, what="beta")


def test_lsqi_start_with_inactive_constraint_and_rank_deficient_H0_is_positive_definite():
    X, T = _stream(100)
    model = OSELM(3, 2, 50, activation="tanh", seed=2)
    lam = model.initialize(X[:10], T[:10], alpha=1e6)  # inactive: 10 rows < 50 nodes
    assert lam == 0.0
    H0 = model.hidden(X[:10])
    assert_rel_close(model.beta, torch.linalg.pinv(H0) @ T[:10], _resolved_cond(H0), 10, what="beta0")
    torch.linalg.cholesky(model.P)
    model.partial_fit(X[10:], T[10:])
    assert bool(torch.isfinite(model.beta).all())


def _null_projector(H0):
    """I - V V^T on the row space of H0 that its Gram matrix resolves (s_i > sqrt(L eps) s_1), and s_r."""
    _, s, Vh = torch.linalg.svd(H0, full_matrices=False)
    keep = s > (H0.shape[1] * torch.finfo(f64).eps) ** 0.5 * s[0]
    V = Vh[keep].T
    return torch.eye(H0.shape[1], dtype=f64) - V @ V.T, float(s[keep][-1])


@pytest.mark.parametrize("n0, rank", [(25, None), (60, 20)])  # N0 = L/2; and N0 > L with repeated directions
def test_original_start_of_a_rank_deficient_chunk_is_the_pseudo_inverse(n0, rank):
    """Spec §2: the original start with N0 < L (or rank < L) uses pinv: beta0 = pinv(H0) T0, and P0 is
    pinv(H0^T H0) on the excited subspace, 1/s_r^2 on the rest: symmetric positive definite."""
    L = 50
    H0, T0 = _problem(n0, L, seed=3, rank=rank)
    rls = RecursiveLeastSquares(L)
    beta0, lam = rls.initialize(H0, T0)
    assert lam == 0.0 and rls.initialized
    k = _resolved_cond(H0)  # of the Gram matrix on the excited subspace; P0 has the same (1 / s_r^2 on the rest)
    assert_rel_close(beta0, torch.linalg.pinv(H0) @ T0, k, L, what="beta0")
    null, s_r = _null_projector(H0)
    assert rls.P.dtype == f64 and torch.equal(rls.P, rls.P.T)
    assert float(torch.linalg.eigvalsh(rls.P).min()) > 0
    torch.linalg.cholesky(rls.P)
    excited = torch.eye(L, dtype=f64) - null
    assert_rel_close(excited @ rls.P @ excited, torch.linalg.pinv(H0.T @ H0, hermitian=True), k, L, what="P0 excited")
    assert_rel_close(null @ rls.P @ null, null / s_r**2, k, L, what="P0 unexcited")
    assert_rel_close(excited @ rls.P @ null, torch.zeros(L, L, dtype=f64), k, L, scale=rls.P.norm(),
                     what="P0 cross term, relative to ||P0||")


def test_original_start_of_an_ill_conditioned_chunk_is_the_pinv_of_its_gram_matrix():
    """Singular values 1, 1e-3 and 1e-10: pinv(H0^T H0) resolves the first two (1e-20 is below float64's
    resolution of the Gram matrix), so beta0 = pinv(H0^T H0) H0^T T0 and P0 is positive definite;
    pinv(H0) T0 would put |T| / 1e-10 into directions H0 barely excited."""
    g, L, n0 = _gen(6), 50, 25
    U = torch.linalg.qr(torch.randn(n0, n0, generator=g, dtype=f64))[0]
    V = torch.linalg.qr(torch.randn(L, n0, generator=g, dtype=f64))[0]
    s = torch.tensor([1.0] * 10 + [1e-3] * 5 + [1e-10] * 10, dtype=f64)
    H0, T0 = (U * s) @ V.T, torch.randn(n0, 3, generator=g, dtype=f64)
    rls = RecursiveLeastSquares(L)
    beta0, _ = rls.initialize(H0, T0)
    gram_pinv = torch.linalg.pinv(H0.T @ H0, hermitian=True)
    assert_rel_close(beta0, gram_pinv @ H0.T @ T0, _resolved_cond(H0), L, what="beta0")  # cond 1e6: 1 and 1e-3
    assert float(beta0.norm()) < 1e5 < float((torch.linalg.pinv(H0) @ T0).norm())
    torch.linalg.cholesky(rls.P)
    null, s_r = _null_projector(H0)
    assert s_r == pytest.approx(1e-3) and float(torch.linalg.eigvalsh(rls.P).max()) == pytest.approx(1e6)


def test_original_start_of_full_rank_is_the_inverse_gram_matrix():
    H0, T0 = _problem(80, 20, seed=4)
    rls = RecursiveLeastSquares(20)
    beta0, lam = rls.initialize(H0, T0)
    assert lam == 0.0
    k = cond(_gram(H0))
    assert_rel_close(rls.P, torch.linalg.inv(H0.T @ H0), k, 20, what="P0")
    assert_rel_close(beta0, torch.linalg.lstsq(H0, T0).solution, k, 20, what="beta0")


@pytest.mark.parametrize("k", [10, 200])
def test_original_start_with_n0_below_l_then_rows_is_least_squares_with_a_prior_on_the_unexcited_subspace(k):
    """After a rank-deficient original start and k more rows, beta is the batch solution of
    ||H beta - T||^2 + s_r^2 ||(I - V V^T) beta||^2 over every row seen, and P its inverse Gram matrix;
    where the rows reach full rank and dominate (k = 200) that is close to plain least squares."""
    L, n0 = 30, 15
    H, T = _problem(n0 + k, L, seed=5)
    rls = RecursiveLeastSquares(L)
    beta, _ = rls.initialize(H[:n0], T[:n0])
    for i in range(n0, n0 + k):
        rls.update(beta, H[i : i + 1], T[i : i + 1])
    null, s_r = _null_projector(H[:n0])
    G = H.T @ H + s_r**2 * null
    k = cond(G)
    assert_rel_close(beta, torch.linalg.solve(G, H.T @ T), k, L, what="beta")
    assert_rel_close(rls.P, torch.linalg.inv(G), k, L, what="P")
    torch.linalg.cholesky(rls.P)
    if k == 200:
        plain = torch.linalg.lstsq(H, T).solution
        assert float((beta - plain).norm()) < 0.05 * float(plain.norm())


def test_original_start_of_an_oselm_with_fewer_rows_than_nodes():
    X, T = _stream(100)
    model = OSELM(3, 2, 50, seed=2)
    model.initialize(X[:10], T[:10])  # N0 = 10 < L = 50: the pseudo-inverse start
    assert model.initialized
    H0 = model.hidden(X[:10])
    assert_rel_close(model.beta, torch.linalg.pinv(H0) @ T[:10], _resolved_cond(H0), 10, what="beta0")
    torch.linalg.cholesky(model.P)


@pytest.mark.parametrize("chunk", [2, 7, 50])
def test_chunks_equal_rows_one_at_a_time(chunk):
    X, T = _stream(400)
    one = OSELM(3, 2, 25, activation="rbf", seed=4)
    many = OSELM(3, 2, 25, activation="rbf", seed=4)
    for m in (one, many):
        m.initialize(X[:40], T[:40], alpha=1.0)
    for i in range(40, 400):
        one.partial_fit(X[i], T[i])
    for i in range(40, 400, chunk):
        many.partial_fit(X[i : i + chunk], T[i : i + chunk])
    k = cond(one.P)  # = cond of the regularised Gram matrix both solve
    assert_rel_close(many.beta, one.beta, k, 25, what="beta")
    assert_rel_close(many.P, one.P, k, 25, what="P")
    assert torch.equal(many.P, many.P.T)


def test_forgetting_factor_tracks_a_drifting_target():
    """With lambda_f < 1 old rows are discounted geometrically: the fit follows a target that jumps."""
    X, T = _stream(1200)
    plain = OSELM(3, 2, 20, seed=0, activation="tanh")
    forget = OSELM(3, 2, 20, seed=0, activation="tanh", forgetting=0.98)
    for m in (plain, forget):
        m.initialize(X[:50], T[:50], alpha=1.0)
        for i in range(50, 1200):
            m.partial_fit(X[i], T[i] + (3.0 if i >= 600 else 0.0))
    def err(m):
        return float((m.predict(X[600:]) - (T[600:] + 3.0)).abs().mean())

    assert err(forget) < 0.5 * err(plain)
    torch.linalg.cholesky(forget.P)
    with pytest.raises(ValueError, match="forgetting"):
        RecursiveLeastSquares(5, forgetting=0.0)
    with pytest.raises(ValueError, match="max_trace"):
        RecursiveLeastSquares(5, forgetting=0.9, max_trace=-1.0)
    assert forget.rls.prior_period == 20 and forget.rls.prior_precision > 0
    with pytest.raises(ValueError, match="forgetting"):
        RecursiveLeastSquares(5, forgetting=1.5)


def test_regularised_forgetting_bounds_P_in_unexcited_directions():
    """Rows that excite only 2 of 10 directions: plain forgetting divides P by lambda_f forever in the
    other 8 (0.9^-3000 > 1e100) and loses positive definiteness. Regularised forgetting decays P^-1
    toward delta I: every eigenvalue of P stays below 1 / (c delta), with forgetting on at every call."""
    g = _gen(3)
    basis = torch.randn(2, 10, generator=g, dtype=f64)
    lf = 0.9
    rls = RecursiveLeastSquares(10, forgetting=lf)
    beta, _ = rls.initialize(torch.randn(30, 10, generator=g, dtype=f64), torch.randn(30, 1, generator=g, dtype=f64), alpha=0.5)
    trace0 = float(rls.trace)
    delta, K = rls.prior_precision, rls.prior_period
    assert K == 10 and delta == pytest.approx(10 / (1e4 * trace0))  # max_trace = 1e4 trace(P0)
    c = K * (1 - lf) * lf ** (K - 1) / (1 - lf**K)  # the floor of P^-1 is c delta I (docs/oselm.md)
    top = 0.0
    for i in range(3000):
        h = torch.randn(1, 2, generator=g, dtype=f64) @ basis
        rls.update(beta, h, torch.randn(1, 1, generator=g, dtype=f64))
        if i % 97 == 0:
            top = max(top, float(torch.linalg.eigvalsh(rls.P)[-1]))
    assert top <= 1 / (c * delta) * (1 + tolerance(1.0, 10))  # eigvalsh: backward stable, a top eigenvalue of cond 1
    assert top >= 0.9 * (1 - lf**K) / (K * (1 - lf) * delta)  # the unexcited directions do reach the prior's level
    assert float(rls.trace) <= 1e4 * trace0 / c
    torch.linalg.cholesky(rls.P)
    assert float(0.9 ** -3000) > 1e100  # what unbounded forgetting would have multiplied P by


def test_P_stays_symmetric_positive_definite_over_1e5_updates():
    L = 16
    g = _gen(7)
    rls = RecursiveLeastSquares(L)
    H0 = torch.rand(40, L, generator=g, dtype=f64)
    beta, _ = rls.initialize(H0, torch.randn(40, 1, generator=g, dtype=f64), alpha=0.5)
    H = torch.rand(100_000, L, generator=g, dtype=f64)  # positive, correlated features like sigmoid nodes
    Y = torch.randn(100_000, 1, generator=g, dtype=f64)
    for i in range(100_000):
        rls.update(beta, H[i : i + 1], Y[i : i + 1])
    P = rls.P
    assert P.dtype == f64
    assert torch.equal(P, P.T)  # symmetrised exactly at every update (0.5 (P + P^T))
    torch.linalg.cholesky(P)
    assert bool(torch.isfinite(beta).all())
    assert int(rls.num_updates) == 100_000


# ------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "x, t, match",
    [
        (torch.tensor([[0.1, float("nan"), 0.2]], dtype=f64), torch.zeros(1, 2, dtype=f64), "X contains NaN"),
        (torch.zeros(1, 3, dtype=f64), torch.tensor([[float("inf"), 0.0]], dtype=f64), "T contains NaN or inf"),
        (torch.zeros(1, 4, dtype=f64), torch.zeros(1, 2, dtype=f64), "X must have 3 columns"),
        (torch.zeros(1, 3, dtype=f64), torch.zeros(1, 5, dtype=f64), "T must have 2 columns"),
        (torch.zeros(2, 3, dtype=f64), torch.zeros(3, 2, dtype=f64), "rows"),
        (torch.zeros(1, 3, dtype=torch.int64), torch.zeros(1, 2, dtype=f64), "floating-point"),
        (torch.zeros(2, 2, 3, dtype=f64), torch.zeros(2, 2, dtype=f64), "2-D"),
    ],
)
def test_bad_input_raises_and_leaves_state_untouched(x, t, match):
    X, T = _stream(100)
    model = OSELM(3, 2, 10, seed=0)
    model.initialize(X[:50], T[:50], alpha=1.0)
    model.partial_fit(X[50:60], T[50:60])
    before = copy.deepcopy(model.state_dict())
    with pytest.raises(ValueError, match=match):
        model.partial_fit(x, t)
    # a chunk with one bad row among good ones is rejected whole
    with pytest.raises(ValueError):
        model.partial_fit(torch.cat([X[60:65], x.reshape(-1, x.shape[-1])[:, :3].to(f64) * float("nan")]), T[60:66])
    for k, v in model.state_dict().items():
        assert (torch.equal(v, before[k]) if isinstance(v, torch.Tensor) else v == before[k]), k


def test_update_before_initialize_is_an_error():
    with pytest.raises(RuntimeError, match="before initialize"):
        OSELM(3, 2, 10, seed=0).partial_fit(torch.zeros(3, dtype=f64), torch.zeros(2, dtype=f64))


# -------------------------------------------------------------------- checkpoints
def test_state_dict_round_trip_continues_bit_identically():
    X, T = _stream(300)
    a = OSELM(3, 2, 15, activation="rbf", seed=5, forgetting=0.995)
    a.initialize(X[:40], T[:40], alpha=0.8)
    for i in range(40, 150):
        a.partial_fit(X[i], T[i])
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = OSELM(3, 2, 15, activation="rbf", seed=999, forgetting=0.995)  # other seed: weights come from the checkpoint
    b.load_state_dict(torch.load(buf))
    assert b.initialized
    for i in range(150, 300):
        a.partial_fit(X[i], T[i])
        b.partial_fit(X[i], T[i])
    assert torch.equal(a.beta, b.beta)
    assert torch.equal(a.P, b.P)
    assert torch.equal(a.predict(X), b.predict(X))


def test_float32_model_keeps_float64_P():
    X, T = _stream(100)
    m = OSELM(3, 2, 10, seed=0, dtype=torch.float32)
    m.initialize(X[:30].float(), T[:30].float(), alpha=1.0)
    m.partial_fit(X[30:].float(), T[30:].float())
    assert m.P.dtype == f64 and m.beta.dtype == torch.float32
