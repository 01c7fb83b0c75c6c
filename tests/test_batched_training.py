"""train_batch: the seeds of one configuration trained side by side, each learner as it would alone."""
import dataclasses

import pytest
import torch

from torchrl_rnql.experiments.batched_training import check_batchable, train_batch
from torchrl_rnql.experiments.checkpoints import load_module
from torchrl_rnql.experiments.config import ConfigError, make_config

BASE = dict(num_hidden=16, init_samples=30, max_train_steps=400, check_every=100, success_steps=150,
            progress=False, tensorboard=False)


@pytest.mark.parametrize("algo", ["rnql", "bpql"])
def test_each_learner_equals_its_batch_of_one(tmp_path, algo):
    cfgs = [make_config(**BASE, algo=algo, seed=s) for s in (5, 9, 13)]
    batch = train_batch(cfgs, tmp_path / "batch")
    alone = train_batch(cfgs[2:], tmp_path / "alone")[0]
    assert torch.equal(batch[2].net.beta, alone.net.beta)
    assert (batch[2].train_steps, batch[2].converged, batch[2].collisions) == (alone.train_steps, alone.converged,
                                                                                alone.collisions)
    for r, cfg in zip(batch, cfgs):
        net, meta = load_module(tmp_path / "batch" / f"{cfg.run_name}.pt", task="avoidance")
        assert torch.equal(net.beta, r.net.beta) and meta["train_steps"] == r.train_steps
        assert r.converged or r.train_steps == BASE["max_train_steps"]


def test_a_converged_learner_freezes(tmp_path):
    cfgs = [make_config(**{**BASE, "max_train_steps": 1500}, seed=s) for s in range(6)]
    results = train_batch(cfgs, tmp_path)
    done = [r for r in results if r.converged]
    assert done, "no learner converged in this setting; pick another"
    for r in done:  # it stopped counting (and learning) when it passed its check
        assert r.train_steps % BASE["check_every"] == 0 and r.train_steps < 1500


def test_tensorboard_has_one_run_per_learner(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfgs = [make_config(**{**BASE, "tensorboard": True}, seed=s) for s in (1, 2)]
    train_batch(cfgs, tmp_path)
    for cfg in cfgs:
        acc = EventAccumulator(str(tmp_path / "tensorboard" / cfg.run_name))
        acc.Reload()
        assert {"losses/td_loss", "charts/temperature", "charts/collisions"} <= set(acc.Tags()["scalars"])


def test_only_seeds_may_differ():
    with pytest.raises(ConfigError, match=r"differ: \['alpha'\]"):
        check_batchable([make_config(seed=0), make_config(seed=1, alpha=2.0)])
    with pytest.raises(ConfigError, match="distinct"):
        check_batchable([make_config(seed=0), make_config(seed=0)])
    check_batchable([make_config(seed=0, forgetting=0.99), make_config(seed=1, forgetting=0.99)])  # batches
    with pytest.raises(ConfigError, match=r"differ: \['forgetting'\]"):
        check_batchable([make_config(seed=0, forgetting=0.99), make_config(seed=1)])
    with pytest.raises(ConfigError, match=r"forgetting: must be in \(0, 1\]"):  # a config made without make_config
        check_batchable([dataclasses.replace(make_config(seed=0), forgetting=1.5)])


def test_forgetting_reaches_the_batched_learners(tmp_path):
    """train_batch with forgetting < 1: each learner still equals its batch of one, bit for bit."""
    cfgs = [make_config(**BASE, forgetting=0.99, seed=s) for s in (5, 9)]
    batch = train_batch(cfgs, tmp_path / "batch")
    alone = train_batch(cfgs[1:], tmp_path / "alone")[0]
    assert torch.equal(batch[1].net.beta, alone.net.beta)
    assert batch[1].train_steps == alone.train_steps
    plain = train_batch([make_config(**BASE, seed=9)], tmp_path / "plain")[0]
    assert not torch.equal(plain.net.beta, alone.net.beta)  # forgetting changed the learning
