"""The robust preset for N learners at once: batched equals single, frozen learners, bad input, exploration."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule

from torchrl_rnql.testing import assert_rel_close
from torchrl_rnql import make_learner
from torchrl_rnql.batched_robust import BatchedEGreedy, BatchedFittedQUpdater, make_batched_robust_learner
from torchrl_rnql.robust import ROBUST, refit_due

D, A = 4, 3
SCALE = (2.0, 1.0, 0.5, 3.0)


def transitions(N, T, seed=0):
    g = torch.Generator().manual_seed(seed)
    for _ in range(T):
        obs = torch.randn(N, D, generator=g, dtype=torch.float64)
        nxt = obs + 0.1 * torch.randn(N, D, generator=g, dtype=torch.float64)
        term = torch.rand(N, 1, generator=g) < 0.05
        yield TensorDict({"observation": obs, "action": torch.randint(0, A, (N,), generator=g),
                          ("next", "observation"): nxt, ("next", "reward"): torch.randn(N, 1, generator=g, dtype=torch.float64),
                          ("next", "terminated"): term, ("next", "done"): term}, batch_size=[N])


def pair(seeds, **opts):
    batched, _ = make_batched_robust_learner(D, A, seeds, input_scale=SCALE, num_hidden=16, **opts)
    singles = [make_learner("rnql", D, Categorical(A), preset="robust", seed=s,
                            preset_options=dict(input_scale=SCALE, num_hidden=16, **opts)) for s in seeds]
    return batched, singles


@pytest.mark.parametrize("remedies", [{}, dict(polyak=0.5, ridge_per_row=0.01)])
def test_batched_equals_single_bit_for_bit_when_the_single_takes_the_same_chunks(remedies):
    """2,000 transitions per learner, a refit every 50: the single FittedQUpdater fed the same 50-row
    chunks computes the same Gram matrices and beta, bit for bit (with the stays-solved remedies too)."""
    seeds, K = [0, 5, 9], 50
    batched, singles = pair(seeds, refit_every=K, refit_fraction=0.0, capacity=5000, sweeps=2, **remedies)
    for i, s in enumerate(singles):
        assert torch.equal(s.net.hidden.weight, batched.net.hidden.weight[i])
    chunk = []
    for td in transitions(3, 2000):
        batched.updater.step(td)
        chunk.append(td)
        if len(chunk) == K:
            rows = torch.stack(chunk, 1)
            for i, s in enumerate(singles):
                s.updater.step(rows[i].clone())
            chunk = []
    for i, s in enumerate(singles):
        assert s.updater.num_refits == int(batched.updater.num_refits[i]) == 40
        assert torch.equal(s.updater.gram, batched.updater.gram[i])
        assert torch.equal(s.net.beta, batched.net.beta[i])
        assert float(s.net.beta.detach().abs().max()) > 0.1


def test_batched_equals_single_with_a_wrapped_ring_and_thinning_refits():
    """One transition at a time, capacity 300 (the ring wraps), refit_fraction 0.2: FittedQUpdater is the
    N = 1 case of the batched updater, so the refits, the Gram matrices and beta are the same bit for bit."""
    seeds = [1, 2]
    batched, singles = pair(seeds, refit_every=20, refit_fraction=0.2, capacity=300, sweeps=2)
    for td in transitions(2, 2000, seed=1):
        batched.updater.step(td)
        for i, s in enumerate(singles):
            s.updater.step(td[i:i + 1].clone())
    for i, s in enumerate(singles):
        assert s.updater.num_refits == int(batched.updater.num_refits[i]) > 30
        batched.updater._flush(i)  # the rows since the last refit join the Gram matrices at the next one
        s.updater.core._flush(0)
        assert torch.equal(batched.updater.gram[i], s.updater.gram)
        assert torch.equal(batched.net.beta[i], s.net.beta)
    # the Gram matrices are those of the ring's rows, recomputed
    up = batched.updater
    H = up._features(0, up.obs[0])
    for a in range(A):
        rows = H[up.action[0] == a]
        assert_rel_close(up.gram[0, a], rows.T @ rows, 1.0, len(rows), what="gram, recomputed")


def test_refits_thin_out_with_refit_fraction():
    assert bool(refit_due(100, 1000, 100, 0.0)) and not bool(refit_due(99, 1000, 100, 0.0))
    assert not bool(refit_due(100, 10_000, 100, 0.05)) and bool(refit_due(500, 10_000, 100, 0.05))
    t = refit_due(torch.tensor([100, 499, 500]), torch.tensor([1000, 10_000, 10_000]), 100, 0.05)
    assert t.tolist() == [True, False, True]


def warmed(total, steps, **opts):
    """Two learners after ``steps`` of ``total`` transitions, the rest of the stream, and a copy of their state."""
    batched, _ = make_batched_robust_learner(D, A, [0, 1], input_scale=SCALE, num_hidden=16, refit_every=10, **opts)
    gen = transitions(2, total)
    for _ in range(steps):
        batched.updater.step(next(gen))
    before = {k: v.clone() for k, v in batched.updater.state_dict().items()}
    return batched, batched.updater, gen, before, batched.net.beta.detach().clone()


def test_an_inactive_learner_stays_unchanged_bit_for_bit():
    batched, up, gen, before, beta = warmed(60, 30)
    active = torch.tensor([True, False])
    for _ in range(30):
        up.step(next(gen), active)
    after = up.state_dict()
    assert torch.equal(batched.net.beta[1], beta[1]) and not torch.equal(batched.net.beta[0], beta[0])
    for k in ("obs", "gram", "counters"):
        assert torch.equal(after[k][1], before[k][1]), k
    assert up.counters[0, 0] == 60 and up.counters[1, 0] == 30


@pytest.mark.parametrize("change, message", [
    (lambda td: td["observation"].__setitem__((1, 2), float("nan")), "NaN"),
    (lambda td: td["action"].__setitem__(0, A), "action"),
    (lambda td: td.set(("next", "reward"), torch.full((2, 1), float("inf"), dtype=torch.float64)), "inf"),
])
def test_bad_input_raises_and_changes_nothing(change, message):
    batched, up, gen, before, beta = warmed(20, 19)
    td = next(gen)
    change(td)
    with pytest.raises(ValueError, match=message):
        up.step(td)
    assert all(torch.equal(v, before[k]) for k, v in up.state_dict().items())
    assert torch.equal(batched.net.beta, beta)


def test_invalid_options_raise():
    with pytest.raises(ValueError, match="unknown robust-preset fields"):
        make_batched_robust_learner(D, A, [0], refit_evry=10)
    with pytest.raises(ValueError, match="input_scale"):
        make_batched_robust_learner(D, A, [0], input_scale=(1.0, 2.0))
    with pytest.raises(ValueError, match="refit_fraction"):
        make_batched_robust_learner(D, A, [0], refit_fraction=1.5)
    with pytest.raises(ValueError, match="polyak"):
        make_batched_robust_learner(D, A, [0], polyak=0.0)
    with pytest.raises(ValueError, match="ridge_per_row"):
        make_batched_robust_learner(D, A, [0], ridge_per_row=-0.1)
    batched, _ = make_batched_robust_learner(D, A, [0])
    with pytest.raises(ValueError, match="trainable_hidden"):
        from torchrl_rnql.batched import BatchedOSELMQNet
        BatchedFittedQUpdater(BatchedOSELMQNet(D, A, 8, [0], trainable_hidden=True))


def test_egreedy_schedule_matches_torchrl_and_a_learner_does_not_depend_on_the_batch():
    explore = BatchedEGreedy([3, 7], eps_init=1.0, eps_end=0.05, eps_frames=1000)
    reference = EGreedyModule(Categorical(A), eps_init=1.0, eps_end=0.05, annealing_num_steps=1000)
    for _ in range(7):
        explore.step(150)
        reference.step(150)
    assert explore.eps.tolist() == pytest.approx([float(reference.eps)] * 2)
    one, two = BatchedEGreedy([7], eps_frames=100), BatchedEGreedy([3, 7], eps_frames=100)
    q = torch.randn(2, 50, A, dtype=torch.float64)
    acts1 = [one.sample(q[1:])[0] for _ in range(3)]
    acts2 = [two.sample(q)[1] for _ in range(3)]
    assert all(torch.equal(a, b) for a, b in zip(acts1, acts2))
    greedy = (acts1[0] == q[1].argmax(-1)).float().mean()
    assert 0.2 < float(greedy) < 0.6  # eps = 1: a uniform action, greedy by chance about 1/3 of the time
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = one(TensorDict(action_value=q[1:, 0], batch_size=[1]))
    assert torch.equal(td["action"], q[1:, 0].argmax(-1))
    with pytest.raises(ValueError, match="eps"):
        BatchedEGreedy([0], eps_init=0.1, eps_end=0.5)


def test_train_batch_trains_the_robust_preset_and_the_config_names_it(tmp_path):
    from torchrl_rnql.experiments.batched_training import train_batch
    from torchrl_rnql.experiments.checkpoints import load_module
    from torchrl_rnql.experiments.config import ConfigError, make_config

    cfgs = [make_config(task="avoidance", algo="rnql", preset="robust", seed=s, max_train_steps=300, check_every=100,
                        success_steps=200, tensorboard=True, progress=False) for s in (0, 1)]
    assert cfgs[0].run_name == "avoidance_rnql-robust_seed0"
    results = train_batch(cfgs, tmp_path)
    for r in results:
        assert 100 <= r.train_steps <= 300 and r.checks >= 1
        net, meta = load_module(r.checkpoint, task="avoidance")
        assert net.num_hidden == ROBUST.num_hidden and torch.equal(net.beta, r.net.beta)
    assert (tmp_path / "tensorboard" / "avoidance_rnql-robust_seed0").is_dir()
    with pytest.raises(ConfigError, match="preset"):
        make_config(algo="bpql", preset="robust")
    with pytest.raises(ConfigError, match="preset"):
        make_config(preset="sturdy")


def test_train_batch_preset_options_change_the_preset_and_are_saved(tmp_path):
    from torchrl_rnql.experiments.batched_training import train_batch
    from torchrl_rnql.experiments.checkpoints import load_module
    from torchrl_rnql.experiments.config import make_config

    cfg = make_config(task="avoidance", algo="rnql", preset="robust", seed=0, max_train_steps=200, check_every=100,
                      success_steps=100, tensorboard=False, progress=False)
    (r,) = train_batch([cfg], tmp_path, preset_options={"num_hidden": 24, "gamma": 0.99})
    net, meta = load_module(r.checkpoint, task="avoidance")
    assert net.num_hidden == 24 and meta["preset_options"] == {"num_hidden": 24, "gamma": 0.99}
    with pytest.raises(ValueError, match="unknown robust-preset fields"):
        train_batch([cfg], tmp_path / "bad", preset_options={"num_hiden": 24})
    with pytest.raises(ValueError, match="apply to preset='robust'"):
        train_batch([make_config(task="avoidance", seed=0, progress=False)], tmp_path / "x",
                    preset_options={"num_hidden": 24})
    assert not (tmp_path / "bad").exists() and not (tmp_path / "x").exists()


def test_a_refit_that_fails_leaves_the_whole_step_undone(monkeypatch):
    # after 19 steps the ring (12) is full: the next step evicts, and the learners' refit is due
    batched, up, gen, before, beta = warmed(40, 19, capacity=12)
    import torchrl_rnql.batched_robust as module

    def broken(*args, **kwargs):
        out, chol = real(*args, **kwargs)
        return out * float("nan"), chol
    real = module.fitted_q_sweeps
    monkeypatch.setattr(module, "fitted_q_sweeps", broken)
    with pytest.raises(ValueError, match="non-finite beta"):
        up.step(next(gen))
    assert all(torch.equal(v, before[k]) for k, v in up.state_dict().items())
    assert torch.equal(batched.net.beta, beta)


def test_rnql_train_preset_robust_resumes_through_train_batch(tmp_path, capsys):
    from torchrl_rnql.experiments.cli import train_main

    from torchrl_rnql.experiments.batched_training import train_batch
    from torchrl_rnql.experiments.config import make_config
    from torchrl_rnql.experiments.training import train

    with pytest.raises(SystemExit):
        train_main(["--preset", "robust", "--resume", str(tmp_path / "x.state.pt")])
    assert "no training state at" in capsys.readouterr().err  # resumed by train_batch (tests/test_faults.py)
    cfg = make_config(preset="robust", max_train_steps=60, check_every=30, progress=False, tensorboard=False)
    alone, (batch,) = train(cfg, tmp_path / "a"), train_batch([cfg], tmp_path / "b")  # train: train_batch, N = 1
    assert torch.equal(alone.net.beta, batch.net.beta) and alone.train_steps == batch.train_steps == 60


def test_rls_between_is_batched_and_the_single_is_its_n1_case():
    """rls_between: RLS steps from P_a between refits, per learner; two singles fed the same rows one at a
    time compute the same P and beta bit for bit, and P stays SPD."""
    seeds = [3, 4]
    batched, singles = pair(seeds, refit_every=40, refit_fraction=0.0, capacity=500, sweeps=1, rls_between=True)
    for td in transitions(2, 300, seed=2):
        batched.updater.step(td)
        for i, s in enumerate(singles):
            s.updater.step(td[i:i + 1].clone())
    up = batched.updater
    assert up.P.shape == (2, A, 16, 16) and bool(up.initialized.all())
    for i, s in enumerate(singles):
        assert torch.equal(up.P[i], s.updater.P) and torch.equal(batched.net.beta[i], s.net.beta)
        assert torch.linalg.eigvalsh(up.P[i]).min() > 0


def test_the_single_sets_the_target_beta_at_each_refit():
    lr = make_learner("rnql", D, Categorical(A), preset="robust", seed=0, delay_value=True,
                      preset_options=dict(input_scale=SCALE, num_hidden=16, refit_every=30))
    target = lr.loss.target_value_network_params
    key = [k for k, v in target.items(True, True) if v.shape == lr.net.beta.shape][0]
    for td in transitions(1, 29):
        lr.updater.step(td)
    assert float(target.get(key).abs().max()) == 0 and lr.updater.num_refits == 0
    lr.updater.step(next(transitions(1, 1, seed=5)))
    assert lr.updater.num_refits == 1 and torch.equal(target.get(key), lr.net.beta.detach())
