"""input_scale="auto", the robust preset's input scales without a per-task table: each observation entry
divided by its space bound where the space bounds it, by its largest |x| over the first frames (the
learner's first refit) where not (torchrl_rnql.batched_robust)."""
import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical

from torchrl_rnql import make_learner
from torchrl_rnql.batched_robust import bounds_scale, make_batched_robust_learner
from torchrl_rnql.robust import INPUT_SCALES

D, A = 4, 3


def transitions(N, T, seed=0, spread=(1.0, 5.0, 0.1, 20.0)):
    g = torch.Generator().manual_seed(seed)
    s = torch.tensor(spread, dtype=torch.float64)
    for _ in range(T):
        obs = torch.randn(N, D, generator=g, dtype=torch.float64) * s
        nxt = obs + 0.1 * torch.randn(N, D, generator=g, dtype=torch.float64) * s
        term = torch.rand(N, 1, generator=g) < 0.05
        yield TensorDict({"observation": obs, "action": torch.randint(0, A, (N,), generator=g),
                          ("next", "observation"): nxt,
                          ("next", "reward"): torch.randn(N, 1, generator=g, dtype=torch.float64),
                          ("next", "terminated"): term, ("next", "done"): term}, batch_size=[N])


def test_the_bounds_rule_gives_the_table_where_the_space_bounds_every_entry():
    """Acrobot's and MountainCar's spaces bound every entry, and the rule gives INPUT_SCALES (to
    float32's rounding of the bounds); CartPole's velocities are unbounded (NaN: from the first frames),
    and its bounded entries are the termination limits' double (4.8, 0.419; the table has 2.4, 0.21)."""
    for task in ("Acrobot-v1", "MountainCar-v0"):
        space = gym.make(task).observation_space
        got = bounds_scale(space.low, space.high)
        assert torch.allclose(got, torch.tensor(INPUT_SCALES[task], dtype=torch.float64), rtol=1e-7, atol=0)
    space = gym.make("CartPole-v1").observation_space
    got = bounds_scale(space.low, space.high)
    assert torch.isnan(got[[1, 3]]).all() and got[[0, 2]].tolist() == pytest.approx([4.8, 0.41887903])
    f32max = float(np.finfo(np.float32).max)  # what some spaces write for "no bound"
    assert torch.isnan(bounds_scale([-f32max, -1.0, 0.0], [f32max, 2.0, 0.0])[[0, 2]]).all()
    assert bounds_scale([-f32max, -1.0, 0.0], [f32max, 2.0, 0.0])[1] == 2.0
    with pytest.raises(ValueError, match="differ in shape"):
        bounds_scale([0.0, 1.0], [1.0])


def test_unbounded_entries_take_their_largest_first_frames_value_at_the_first_refit():
    bounds = ([-2.0, -np.inf, -0.5, -np.inf], [2.0, np.inf, 0.5, np.inf])
    learner, _ = make_batched_robust_learner(D, A, [3, 8], input_scale="auto", observation_bounds=bounds,
                                             num_hidden=16, refit_every=40, refit_fraction=0.0, capacity=500)
    up, net = learner.updater, learner.net
    raw, _ = make_batched_robust_learner(D, A, [3, 8], num_hidden=16)  # the same draws, nothing folded
    assert torch.equal(net.hidden.weight[..., [1, 3]], raw.net.hidden.weight[..., [1, 3]])
    assert torch.equal(net.hidden.weight[..., 0], raw.net.hidden.weight[..., 0] / 2.0)
    assert torch.isnan(up.input_scale[:, [1, 3]]).all() and up.input_scale[:, [0, 2]].tolist() == [[2.0, 0.5]] * 2
    seen = []
    for td in transitions(2, 40):
        seen.append(td)
        up.step(td)
    assert bool(up.initialized.all())  # the 40th frame refitted
    obs = torch.stack([td["observation"] for td in seen], 1)
    nxt = torch.stack([td["next", "observation"] for td in seen], 1)
    want = torch.maximum(obs.abs().amax(1), nxt.abs().amax(1))  # (N, D): per learner, its own frames
    assert torch.equal(up.input_scale[:, [1, 3]], want[:, [1, 3]])
    assert torch.equal(net.hidden.weight[..., 1], raw.net.hidden.weight[..., 1] / want[:, 1:2])
    weight = net.hidden.weight.clone()
    for td in transitions(2, 100, seed=1, spread=(1.0, 50.0, 0.1, 200.0)):  # larger values later change nothing
        up.step(td)
    assert torch.equal(net.hidden.weight, weight)
    # a state_dict round trip (what a resumed run loads) keeps the scale
    other, _ = make_batched_robust_learner(D, A, [3, 8], input_scale="auto", observation_bounds=bounds,
                                           num_hidden=16, refit_every=40, refit_fraction=0.0, capacity=500)
    other.updater.load_state_dict(up.state_dict())
    assert torch.equal(other.updater.input_scale, up.input_scale)


def test_a_learner_scales_alike_alone_and_in_a_batch():
    """Learner i's scale comes from its own replay: alone (N = 1) it folds the same numbers, bit for bit."""
    opts = dict(input_scale="auto", num_hidden=16, refit_every=30, refit_fraction=0.0, capacity=300)
    batch, _ = make_batched_robust_learner(D, A, [1, 2], **opts)
    alone, _ = make_batched_robust_learner(D, A, [2], **opts)
    for td in transitions(2, 90):
        batch.updater.step(td)
        alone.updater.step(td[1:].clone())
    assert torch.equal(batch.updater.input_scale[1], alone.updater.input_scale[0])
    assert torch.equal(batch.net.hidden.weight[1], alone.net.hidden.weight[0])
    assert torch.equal(batch.net.beta[1], alone.net.beta[0])
    assert not torch.isnan(batch.updater.input_scale).any()


def test_a_first_refit_that_fails_leaves_the_scale_pending(monkeypatch):
    import torchrl_rnql.batched_robust as module

    learner, _ = make_batched_robust_learner(D, A, [0], input_scale="auto", num_hidden=16, refit_every=20,
                                             refit_fraction=0.0, capacity=200)
    up = learner.updater
    gen = transitions(1, 20)
    for _ in range(19):
        up.step(next(gen))
    weight = learner.net.hidden.weight.clone()
    real = module.fitted_q_sweeps
    monkeypatch.setattr(module, "fitted_q_sweeps", lambda *a, **k: (real(*a, **k)[0] * float("nan"), None))
    with pytest.raises(ValueError, match="non-finite beta"):
        up.step(next(gen))
    assert torch.isnan(up.input_scale).all() and torch.equal(learner.net.hidden.weight, weight)


def test_auto_is_refused_where_it_is_not_built():
    with pytest.raises(ValueError, match="the rule 'auto' is the batched learner's"):
        make_learner("rnql", D, Categorical(A), preset="robust", preset_options={"input_scale": "auto"})
    with pytest.raises(ValueError, match="numbers, None or 'auto'"):
        make_batched_robust_learner(D, A, [0], input_scale="max")
    with pytest.raises(ValueError, match="4 entries expected"):
        make_batched_robust_learner(D, A, [0], input_scale="auto", observation_bounds=([0.0], [1.0]))


def test_train_batch_gives_auto_the_envs_space_bounds(tmp_path):
    """rnql-train's loop with input_scale "auto" and two learners: the robot env's space bounds every range
    (0 to 1), so each learner's scale is 1 and its module equals the raw-input one's, bit for bit."""
    from torchrl_rnql.experiments.batched_training import train_batch
    from torchrl_rnql.experiments.config import make_config

    cfgs = [make_config(task="avoidance", algo="rnql", preset="robust", seed=s, max_train_steps=150, check_every=100,
                        success_steps=50, tensorboard=False, progress=False) for s in (0, 1)]
    small = {"num_hidden": 16, "refit_every": 50}
    auto = train_batch(cfgs, tmp_path / "auto", preset_options={**small, "input_scale": "auto"})
    raw = train_batch(cfgs, tmp_path / "raw", preset_options=small)
    for a, r in zip(auto, raw):
        assert a.train_steps == r.train_steps and torch.equal(a.net.beta, r.net.beta)
        assert float(a.net.beta.abs().max()) > 0  # it refitted
