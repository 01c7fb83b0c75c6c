"""Batched DQN (torchrl_rnql.batched_dqn; docs/batched.md, "Batched DQN").

Learner i of a batch is TorchRL's single DQN (DQNLoss(delay_value=True) on an MLP, Adam,
clip_grad_norm_, HardUpdate) fed the same minibatches; it does not depend on N; a frozen learner
stays unchanged bit for bit; bad input changes nothing.
"""
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical
from torchrl.modules import MLP, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate

from torchrl_rnql.batched import BatchedDQNUpdater, BatchedMLPQNet, make_batched_learner
from torchrl_rnql.batched_common import replay_seed
from torchrl_rnql.batched_dqn import seeded_mlp
from torchrl_rnql.evaluation import GreedyQPolicy
from torchrl_rnql.experiments.checkpoints import CheckpointError, load_module, save_module
from torchrl_rnql.experiments.config import ConfigError, make_config

D, A, CELLS = 5, 5, (16, 16)
OPTS = dict(gamma=0.9, lr=1e-2, replay_size=48, batch_size=16, target_update=25)


def _transitions(n_learners: int, steps: int, seed: int = 0):
    """Per learner, its own stream of random transitions (independent of ``n_learners``)."""
    out = []
    for i in range(n_learners):
        g = torch.Generator().manual_seed(seed + 100 * i)
        out.append(dict(observation=torch.randn(steps, D, generator=g),
                        action=torch.randint(0, A, (steps,), generator=g),
                        reward=torch.randn(steps, generator=g) * 4,  # large: the clip acts on some steps
                        next_observation=torch.randn(steps, D, generator=g),
                        terminated=torch.rand(steps, generator=g) < 0.1))
    return out


def _run_batch(seeds, streams, steps, active=None):
    learner = make_batched_learner("dqn", D, A, seeds, dqn_cells=CELLS, **OPTS)
    for t in range(steps):
        learner.updater.update(*(torch.stack([s[k][t] for s in streams]) for k in
                                 ("observation", "action", "reward", "next_observation", "terminated")),
                               active=None if active is None else active(t))
    return learner


def _torchrl_reference(seed, stream, steps):
    """TorchRL's own DQN pieces, fed the minibatches the convention defines (same ring buffer, same indices)."""
    mlp = seeded_mlp(D, A, CELLS, seed)
    spec = Categorical(A)
    loss = DQNLoss(QValueActor(mlp, spec=spec, in_keys=["observation"]), delay_value=True, action_space=spec)
    loss.make_value_estimator(gamma=OPTS["gamma"])
    optim = torch.optim.Adam(loss.parameters(), lr=OPTS["lr"])
    target = HardUpdate(loss, value_network_update_interval=OPTS["target_update"])
    C, B = OPTS["replay_size"], OPTS["batch_size"]
    ring = {k: [None] * C for k in stream}
    gen = torch.Generator().manual_seed(replay_seed(seed))
    clipped = 0
    for t in range(steps):
        for k in stream:
            ring[k][t % C] = stream[k][t]
        stored = min(t + 1, C)
        if stored < B:
            continue
        idx = torch.randint(stored, (B,), generator=gen).tolist()
        pick = {k: torch.stack([ring[k][j] for j in idx]) for k in ring}
        term = pick["terminated"].unsqueeze(-1)
        batch = TensorDict(observation=pick["observation"], action=pick["action"],
                           next=TensorDict(observation=pick["next_observation"], reward=pick["reward"].unsqueeze(-1),
                                           terminated=term, done=term, batch_size=[B]), batch_size=[B])
        optim.zero_grad()
        loss(batch)["loss"].backward()
        clipped += float(torch.nn.utils.clip_grad_norm_(list(loss.parameters()), 10.0)) > 10.0
        optim.step()
        target.step()
    return mlp, clipped


def test_each_learner_is_torchrl_dqn_fed_the_same_minibatches():
    seeds, steps = [3, 11, 42, 7], 215  # 200 gradient steps, the ring buffer wraps 4 times
    streams = _transitions(4, steps)
    batch = _run_batch(seeds, streams, steps)
    assert batch.updater.grad_steps.tolist() == [200] * 4
    for i, seed in enumerate(seeds):
        reference, clipped = _torchrl_reference(seed, streams[i], steps)
        assert 10 < clipped < 200  # the gradient-norm clip acted on some steps, not all
        for mine, theirs in zip(batch.net.learner(i).parameters(), reference.parameters()):
            torch.testing.assert_close(mine, theirs, rtol=0, atol=1e-5)


def test_initial_weights_follow_the_seeding_convention_and_learner_i_ignores_n():
    net = BatchedMLPQNet(D, A, [4, 9], num_cells=CELLS)
    torch.manual_seed(9)
    single = MLP(in_features=D, out_features=A, num_cells=list(CELLS))
    assert all(torch.equal(a, b) for a, b in zip(net.learner(1).parameters(), single.parameters()))
    steps = 120
    streams = _transitions(5, steps, seed=1)
    five = _run_batch([1, 2, 3, 4, 5], streams, steps)
    alone = _run_batch([3], streams[2:3], steps)
    for mine, theirs in zip(five.net.learner(2).parameters(), alone.net.learner(0).parameters()):
        torch.testing.assert_close(mine, theirs, rtol=0, atol=1e-6)


def test_frozen_learners_are_unchanged_bit_for_bit():
    steps = 80
    streams = _transitions(3, steps, seed=2)
    streams[1]["reward"][40:] = float("nan")  # a frozen learner's rows are not even read
    learner = _run_batch([0, 1, 2], streams, steps, active=lambda t: torch.tensor([True, t < 40, True]))
    upd = learner.updater
    snapshot = {k: v.clone() for k, v in upd.state_dict().items() if isinstance(v, torch.Tensor)}
    params = [p.detach().clone() for p in learner.net.params]
    gen = upd.generators[1].get_state()
    frozen = torch.tensor([True, False, True])
    for t in range(20):
        upd.update(torch.randn(3, D), torch.randint(0, A, (3,)), torch.randn(3), torch.randn(3, D),
                   torch.zeros(3, dtype=torch.bool), active=frozen)
    for k, v in upd.state_dict().items():
        if isinstance(v, torch.Tensor) and v.shape[:1] == (3,):
            assert torch.equal(v[1], snapshot[k][1]), k
    assert all(torch.equal(p[1], q[1]) for p, q in zip(learner.net.params, params))
    assert torch.equal(upd.generators[1].get_state(), gen)
    assert upd.grad_steps[1] == 40 - OPTS["batch_size"] + 1


def test_learners_at_different_adam_step_counts_each_follow_their_own_run():
    """torch.optim.Adam over the stacked parameters has one step count per tensor: a learner that
    started later is stepped with its own count (bias corrections), as it would be alone."""
    steps, late = 90, 13
    streams = _transitions(3, steps, seed=3)
    batch = _run_batch([0, 1, 2], streams, steps, active=lambda t: torch.tensor([True, t >= late, True]))
    assert batch.updater.grad_steps.tolist() == [steps - 15, steps - late - 15, steps - 15]
    shifted = {k: v[late:] for k, v in streams[1].items()}  # learner 1 saw only these transitions
    for i, stream, n in ((1, shifted, steps - late), (2, streams[2], steps)):
        alone = _run_batch([i], [stream], n)
        for mine, theirs in zip(batch.net.learner(i).parameters(), alone.net.learner(0).parameters()):
            torch.testing.assert_close(mine, theirs, rtol=0, atol=1e-6)
    mixed = _run_batch([0, 1, 2], streams, steps)  # the same learners all at one count: learner 1 differs
    assert not torch.equal(mixed.net.params[0][1], batch.net.params[0][1])


def test_bad_input_raises_and_changes_nothing():
    learner = make_batched_learner("dqn", 3, 2, [0, 1], dqn_cells=(4,), batch_size=1, replay_size=4)
    upd = learner.updater
    ok = dict(observation=torch.zeros(2, 3), action=torch.tensor([0, 1]), reward=torch.ones(2),
              next_observation=torch.zeros(2, 3), terminated=torch.zeros(2, dtype=torch.bool))
    before = {k: v.clone() for k, v in upd.state_dict().items() if isinstance(v, torch.Tensor)}
    weights = [p.detach().clone() for p in learner.net.params]
    for change, match in [(dict(reward=torch.tensor([1.0, float("nan")])), r"learners \[1\].*NaN"),
                          (dict(action=torch.tensor([0, 2])), r"\[0, 2\)"),
                          (dict(action=torch.tensor([-1, 0])), r"\[0, 2\)"),
                          (dict(reward=torch.ones(3)), "reward must have shape"),
                          (dict(observation=torch.zeros(2, 4)), "observation must be")]:
        with pytest.raises(ValueError, match=match):
            upd.update(**{**ok, **change})
    assert all(torch.equal(v, before[k]) for k, v in upd.state_dict().items() if isinstance(v, torch.Tensor))
    assert all(torch.equal(p, q) for p, q in zip(learner.net.params, weights))
    upd.update(**ok)
    assert upd.grad_steps.tolist() == [1, 1]
    with pytest.raises(ValueError, match="batch_size <= replay_size"):
        BatchedDQNUpdater(learner.net, batch_size=8, replay_size=4)
    with pytest.raises(ValueError, match="observation must be"):
        learner.net(torch.zeros(3, 3))
    with pytest.raises(ValueError, match="algo must be"):
        make_batched_learner("sarsa", 3, 2, [0])


def test_greedy_policy_of_an_mlp_takes_the_torch_actions():
    net = BatchedMLPQNet(D, A, [5], num_cells=(32, 32)).learner(0)
    obs = torch.randn(2000, D, generator=torch.Generator().manual_seed(0)) * 3
    policy = GreedyQPolicy(net)
    np.testing.assert_allclose(policy.q_values(obs.numpy()), net(obs).detach().numpy(), rtol=0, atol=1e-5)
    assert [policy(o) for o in obs.numpy()] == net(obs).argmax(-1).tolist()
    with pytest.raises(TypeError, match="GreedyQPolicy"):
        GreedyQPolicy(torch.nn.Sequential(torch.nn.Linear(5, 5), torch.nn.GELU()))


def test_checkpoint_round_trip_and_malformed_mlp_checkpoints(tmp_path):
    net = BatchedMLPQNet(D, A, [5, 6], num_cells=(8, 8)).learner(1)
    path = save_module(tmp_path / "m.pt", net, task="avoidance", algo="dqn", config={"algo": "dqn"})
    loaded, meta = load_module(path, task="avoidance")
    assert isinstance(loaded, MLP) and meta["net_kwargs"]["num_cells"] == [8, 8] and meta["algo"] == "dqn"
    assert all(torch.equal(a, b) for a, b in zip(loaded.parameters(), net.parameters()))
    ckpt = torch.load(path, weights_only=True)
    for kwargs, match in [({**ckpt["net_kwargs"], "num_cells": []}, "num_cells"),
                          ({**ckpt["net_kwargs"], "num_cells": [8, "8"]}, "num_cells"),
                          ({**ckpt["net_kwargs"], "num_cells": [8, 9]}, "does not fit"),
                          ({k: v for k, v in ckpt["net_kwargs"].items() if k != "num_cells"}, "num_cells")]:
        torch.save({**ckpt, "net_kwargs": kwargs}, tmp_path / "bad.pt")
        with pytest.raises(CheckpointError, match=match):
            load_module(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="trainable_hidden|dqn"):
        torch.save({**ckpt, "algo": "rnql"}, tmp_path / "bad.pt")
        load_module(tmp_path / "bad.pt")


def test_config_validates_the_dqn_options():
    cfg = make_config(algo="dqn", dqn_cells=32, batch_size=8, replay_size=100, target_update=50)
    assert cfg.run_name == "avoidance_dqn_seed0"
    for values, match in [(dict(batch_size=0), "batch_size"), (dict(replay_size=0), "replay_size"),
                          (dict(target_update=0), "target_update"), (dict(dqn_cells=0), "dqn_cells"),
                          (dict(batch_size=64, replay_size=32), "replay_size")]:
        with pytest.raises(ConfigError, match=match):
            make_config(algo="dqn", **values)


def test_train_batch_trains_dqn_and_writes_modules(tmp_path):
    from torchrl_rnql.experiments.batched_training import train_batch

    cfgs = [make_config(algo="dqn", seed=s, lr=1e-3, dqn_cells=16, batch_size=16, replay_size=200, target_update=50,
                        max_train_steps=300, check_every=100, success_steps=100, progress=False, tensorboard=False)
            for s in (1, 2)]
    results = train_batch(cfgs, tmp_path)
    for r, cfg in zip(results, cfgs):
        assert r.converged or r.train_steps == 300
        assert r.lsqi_lambda == 0.0 and r.checks >= 1
        net, meta = load_module(tmp_path / f"{cfg.run_name}.pt", task="avoidance")
        assert meta["algo"] == "dqn" and meta["train_steps"] == r.train_steps
        assert all(torch.equal(a, b) for a, b in zip(net.parameters(), r.net.parameters()))


def test_rnql_train_algo_dqn_runs_one_batched_learner_and_resumes_through_train_batch(tmp_path, capsys):
    from torchrl_rnql.experiments.cli import train_main
    from torchrl_rnql.experiments.training import train

    flags = ["--algo", "dqn", "--lr", "0.001", "--dqn_cells", "8", "--batch_size", "8", "--max_train_steps", "120",
             "--check_every", "60", "--success_steps", "50", "--progress", "false", "--tensorboard", "false"]
    assert train_main([*flags, "--out", str(tmp_path)]) == 0
    assert "avoidance dqn seed 0" in capsys.readouterr().out
    load_module(tmp_path / "avoidance_dqn_seed0.pt", task="avoidance")
    with pytest.raises(SystemExit):  # --resume goes to train_batch's state files (tests/test_faults.py)
        train_main([*flags, "--resume", str(tmp_path / "x.state.pt")])
    assert "no training state at" in capsys.readouterr().err
    cfg = make_config(algo="dqn", lr=0.001, dqn_cells=8, batch_size=8, max_train_steps=120, check_every=60,
                      success_steps=50, progress=False, tensorboard=False)
    alone = train(cfg, tmp_path / "train")  # train is train_batch with one learner, the command's too
    command = load_module(tmp_path / "avoidance_dqn_seed0.pt", task="avoidance")[0].state_dict()
    for (name, a), b in zip(alone.net.state_dict().items(), command.values(), strict=True):
        assert torch.equal(a, b), name
