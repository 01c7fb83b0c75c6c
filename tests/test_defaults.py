"""One table of defaults (torchrl_rnql.defaults): every entry point builds the same learner from the same arguments."""
import dataclasses
import inspect

import pytest
from torchrl.data import Categorical

from torchrl_rnql import BoltzmannModule, OSELMUpdater, make_learner
from torchrl_rnql.batched import BatchedBoltzmann, BatchedRNQLUpdater, make_batched_learner
from torchrl_rnql.defaults import BOLTZMANN, LEARNERS, learner_defaults
from torchrl_rnql.experiments.config import TrainConfig, make_config
from torchrl_rnql.oselm.batched import BatchedRLS

# TrainConfig's names for the table's entries where they differ
_CONFIG_NAME = {"decay": "temperature_decay"}


def _signature_defaults(fn) -> dict:
    return {k: p.default for k, p in inspect.signature(fn).parameters.items() if p.default is not inspect.Parameter.empty}


@pytest.mark.parametrize("fn", [OSELMUpdater.__init__, BatchedRNQLUpdater.__init__, BatchedRLS.__init__,
                                make_learner, make_batched_learner])
def test_rnql_signatures_read_the_table(fn):
    given = _signature_defaults(fn)
    shared = {k: v for k, v in LEARNERS["rnql"].items() if k in given and given[k] is not None}
    assert shared, fn
    for k, v in shared.items():
        assert given[k] == v, (fn.__qualname__, k)


def test_bpql_dqn_and_robust_signatures_read_their_tables():
    from torchrl_rnql import FittedQUpdater, ROBUST, make_bpql
    from torchrl_rnql.batched import BatchedBPQLUpdater
    from torchrl_rnql.batched_dqn import BatchedDQNUpdater
    from torchrl_rnql.batched_robust import BatchedFittedQUpdater

    for algo, fns in (("bpql", [make_bpql, BatchedBPQLUpdater.__init__]), ("dqn", [BatchedDQNUpdater.__init__])):
        for fn in fns:
            given = _signature_defaults(fn)
            shared = {k: v for k, v in LEARNERS[algo].items() if k in given}
            assert shared and all(given[k] == v for k, v in shared.items()), (fn.__qualname__, shared, given)
    for fn in (FittedQUpdater.__init__, BatchedFittedQUpdater.__init__):
        given = _signature_defaults(fn)
        fields = {f.name for f in dataclasses.fields(ROBUST)} & set(given)
        assert len(fields) >= 8 and all(given[k] == getattr(ROBUST, k) for k in fields), fn.__qualname__


@pytest.mark.parametrize("cls", [BoltzmannModule.__init__, BatchedBoltzmann.__init__])
def test_exploration_signatures_read_the_table(cls):
    given = _signature_defaults(cls)
    assert {k: given[k] for k in BOLTZMANN} == BOLTZMANN


@pytest.mark.parametrize("algo", ["rnql", "bpql", "dqn"])
def test_train_config_defaults_are_the_table(algo):
    cfg = make_config(algo=algo)
    for k, v in {**learner_defaults(algo), **BOLTZMANN}.items():
        name = _CONFIG_NAME.get(k, k)
        if name == "dqn_cells":
            assert (cfg.dqn_cells,) * 2 == v
        elif name in {f.name for f in dataclasses.fields(TrainConfig)}:
            assert getattr(cfg, name) == v, (algo, name)


def _built(learner, batched: bool) -> dict:
    """What a built learner computes with, read back from its objects."""
    u, net = learner.updater, learner.net
    out = {}
    if learner.algo == "rnql":
        out.update(covariance=u.covariance, init=u.init, init_samples=u.init_samples, alpha=u.alpha, eta=u.eta,
                   num_hidden=net.num_hidden)
        out["gamma"] = u.gamma if batched else float(learner.loss.value_estimator.gamma)
    elif learner.algo == "bpql":
        out["num_hidden"] = net.num_hidden
        out["lr"] = u.lr if batched else 2 * u.optimizer.param_groups[0]["lr"]  # make_bpql: SGD on 0.5 delta^2
    else:
        out["lr"] = u.lr if batched else u.optimizer.param_groups[0]["lr"]
    return out


@pytest.mark.parametrize("algo", ["rnql", "bpql", "dqn"])
def test_single_and_batched_factories_build_the_same_learner(algo):
    single = _built(make_learner(algo, 5, Categorical(5)), batched=False)
    batched = _built(make_batched_learner(algo, 5, 5, [0]), batched=True)
    assert single.keys() == batched.keys() and single
    for k in single:
        if isinstance(single[k], float):  # TorchRL's estimator holds gamma in float32
            assert single[k] == pytest.approx(batched[k], rel=1e-6), k
        else:
            assert single[k] == batched[k], k
        if k in learner_defaults(algo):
            assert batched[k] == learner_defaults(algo)[k], k


def test_an_unknown_algorithm_is_named():
    with pytest.raises(ValueError, match="algo must be one of"):
        learner_defaults("ppo")
