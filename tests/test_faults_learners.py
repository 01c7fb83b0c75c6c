"""Learners, rnql-swap-dqn, rnql-navigate and worlds under bad input (docs/reliability.md)."""
import pytest

from torchrl_rnql.experiments.cli import navigate_main, swap_main


def _fail(main, argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    return exc.value.code, err


@pytest.mark.parametrize("argv, message", [
    (["--gamma", "1.5"], "gamma: must be in [0, 1], got 1.5"),
    (["--gamma", "-1"], "gamma: must be in [0, 1], got -1.0"),
    (["--learning_starts", "-5"], "learning_starts: must be >= 0, got -5"),
    (["--target_update", "-1"], "target_update: must be >= 0, got -1"),
    (["--algo", "rnql", "--alpha", "-1"], "alpha: must be > 0, got -1.0"),
    (["--algo", "rnql", "--forgetting", "0"], "forgetting: must be in [0.001, 1], got 0.0"),
    (["--algo", "rnql", "--forgetting", "2"], "forgetting: must be in [0.001, 1], got 2.0"),
    (["--lr", "-1"], "lr: must be > 0, got -1.0"),
    (["--replay_size", "-1"], "replay_size: must be >= 0, got -1"),
    (["--total_frames", "50", "--frames_per_batch", "100"], "frames_per_batch: must be <= total_frames (50), got 100"),
    (["--algo", "rnql", "--preset", "robust", "--total_frames", "20"], "frames_per_batch: must be <= total_frames (20), got 50"),
    (["--seed", "-1"], "seed: a seed must be in [0, 2**32 - 1], got -1"),
    (["--seed", str(2**32)], "seed: a seed must be in [0, 2**32 - 1]"),
    (["--num_hidden", "0"], "num_hidden: must be >= 1, got 0"),
    (["--eval_episodes", "0"], "eval_episodes: must be >= 1, got 0"),
    (["--env", "Pendulum-v1"], "env: 'Pendulum-v1' has a Box action space"),
    (["--device", "foo"], "device: 'foo' is not a device of this machine"),
    (["--device", "cuda:99"], "device: 'cuda:99' is not a device of this machine"),
])
def test_swap_dqn_options_outside_their_domain_are_one_line_exit_2(argv, message, capsys, tmp_path):
    """rnql-swap-dqn: every numeric option, the seed, the env's action space and the device are checked
    before any work (before: gamma 1.5 / -1, learning_starts -5, target_update -1 ran and exited 0; the
    others gave tracebacks)."""
    out = tmp_path / "o"
    code, err = _fail(swap_main, [*argv, "--out", str(out)], capsys)
    assert code == 2 and message in err, err
    assert err.startswith("rnql-swap-dqn: error:") and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()  # refused before anything was written


def test_swap_dqn_and_train_read_one_domain_table():
    """The domains of rnql-swap-dqn's options shared with rnql-train are TrainConfig's entries (one table)."""
    from torchrl_rnql.experiments import config

    for name in ("num_hidden", "init_samples", "batch_size", "alpha", "forgetting", "lr"):
        assert config.SWAP_DOMAINS[name] is config.DOMAINS[name]
    with pytest.raises(config.ConfigError, match=r"forgetting: must be in \[0.001, 1\]"):
        config.make_config(forgetting=1e-4)
    with pytest.raises(config.ConfigError, match=r"forgetting: must be in \[0.001, 1\]"):
        config.make_swap_args(forgetting=1e-4)


@pytest.mark.parametrize("argv, message", [
    (["--safe_distance", "1e400"], "safe_distance: expected a finite float, got inf"),
    (["--safe_distance", "-1"], "safe_distance: must be > 0, got -1.0"),
    (["--safe_distance", "0"], "safe_distance: must be > 0, got 0.0"),
    (["--max_steps", "0"], "max_steps: must be >= 1, got 0"),
])
def test_navigate_numeric_options_outside_their_domain_are_one_line_exit_2(argv, message, capsys, tmp_path):
    """rnql-navigate: max_steps >= 1 and safe_distance finite and > 0, checked first (before:
    --safe_distance 1e400 reached the environment and died in a ValueError traceback)."""
    code, err = _fail(navigate_main, [*argv, "--world", "simple", "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------------ divergence
def _transitions(n, d=4, *, reward=None, observation=None, num_actions=3, dtype=None):
    import torch
    from tensordict import TensorDict

    dtype = dtype or torch.float32
    rew = torch.rand(n, 1, dtype=dtype) if reward is None else torch.full((n, 1), reward, dtype=dtype)
    obs = torch.rand(n, d, dtype=dtype)
    if observation is not None:
        obs[0, 0] = observation
    return TensorDict({"observation": obs, "action": torch.randint(num_actions, (n,)),
                       ("next", "observation"): torch.rand(n, d, dtype=dtype), ("next", "reward"): rew,
                       ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
                       ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool)}, [n])


def _state(learner):
    import copy

    return ([p.detach().clone() for p in learner.net.parameters()], copy.deepcopy(learner.updater.state_dict()))


def _same(a, b):
    import torch

    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    return a == b


@pytest.mark.parametrize("algo", ["bpql", "dqn"])
@pytest.mark.parametrize("bad", [dict(reward=float("nan")), dict(reward=float("inf")), dict(observation=float("nan"))])
def test_gradient_updater_refuses_a_non_finite_batch_leaving_state_unchanged(algo, bad):
    """GradientUpdater (BPQL, DQN) refuses a NaN/inf reward or observation, naming the key, and changes
    nothing (before: make_bpql's step took a NaN reward and every weight became NaN)."""
    from torchrl.data import Categorical

    from torchrl_rnql import make_learner

    learner = make_learner(algo, 4, Categorical(3), num_hidden=10, dqn_cells=(8,))
    learner.updater.step(_transitions(4))
    before = _state(learner)
    with pytest.raises(ValueError, match="contains NaN or inf"):
        learner.updater.step(_transitions(4, **bad))
    assert _same(_state(learner), before)


@pytest.mark.parametrize("algo", ["bpql", "dqn"])
def test_batched_gradient_updaters_refuse_a_non_finite_batch_leaving_state_unchanged(algo):
    """The batched BPQL and DQN updaters refuse a NaN reward the same way, their state unchanged."""
    import torch

    from torchrl_rnql.batched import make_batched_learner

    learner = make_batched_learner(algo, 4, 3, seeds=[0, 1], num_hidden=10, dqn_cells=(8,), batch_size=2, replay_size=8)
    for _ in range(3):
        learner.updater.step(_transitions(2, dtype=torch.float64))
    before = ([p.detach().clone() for p in learner.net.parameters()],
              {k: v.clone() for k, v in learner.updater.state_dict().items() if isinstance(v, torch.Tensor)})
    with pytest.raises(ValueError, match="NaN or inf"):
        learner.updater.step(_transitions(2, reward=float("nan"), dtype=torch.float64))
    after = ([p.detach().clone() for p in learner.net.parameters()],
             {k: v.clone() for k, v in learner.updater.state_dict().items() if isinstance(v, torch.Tensor)})
    assert _same(after, before)


def test_a_diverging_gradient_updater_raises_divergence_error_naming_step_and_lr():
    """BPQL at lr 1e300: DivergenceError (a ValueError) naming the learning step and the learning rate
    (before: the weights silently became NaN)."""
    import torch
    from torchrl.data import Categorical

    from torchrl_rnql import DivergenceError, make_learner

    torch.manual_seed(0)
    learner = make_learner("bpql", 4, Categorical(3), num_hidden=20, lr=1e300)
    with pytest.raises(DivergenceError, match=r"at learning step \d+: the learning rate 1e\+300 is too large"):
        for _ in range(20):
            learner.updater.step(_transitions(1, dtype=torch.float64))
    assert issubclass(DivergenceError, ValueError)


@pytest.mark.parametrize("algo, lr", [("bpql", 1e300), ("dqn", 1e30)])
def test_a_diverging_batched_updater_raises_divergence_error_naming_the_learners(algo, lr):
    """Batched BPQL (lr 1e300) and DQN (lr 1e30): DivergenceError naming the learners and the step."""
    import torch

    from torchrl_rnql import DivergenceError
    from torchrl_rnql.batched import make_batched_learner

    torch.manual_seed(0)
    learner = make_batched_learner(algo, 4, 3, seeds=[0, 1], num_hidden=10, dqn_cells=(8,), batch_size=2,
                                   replay_size=8, lr=lr)
    with pytest.raises(DivergenceError, match=r"the weights of learners \[.*\] became NaN or inf at learning step"):
        for _ in range(30):
            learner.updater.step(_transitions(2, reward=100.0, dtype=torch.float64))


def test_batched_boltzmann_refuses_non_finite_q_values_naming_the_learners():
    """NaN or inf Q-values of some learners: DivergenceError naming them, nothing drawn (before: the
    inverse CDF of a NaN row picked action 0, silently)."""
    import copy

    import torch

    from torchrl_rnql import DivergenceError
    from torchrl_rnql.exploration import BatchedBoltzmann

    explore = BatchedBoltzmann([0, 1, 2])
    explore.sample(torch.zeros(3, 4))
    before = copy.deepcopy(explore.state_dict())
    q = torch.zeros(3, 4)
    q[1, 2], q[2, 0] = float("nan"), float("inf")
    with pytest.raises(DivergenceError, match=r"the Q-values of learners \[1, 2\] became NaN or inf"):
        explore.sample(q)
    after = explore.state_dict()
    assert before.keys() == after.keys()
    for k, v in after.items():  # the generators and their unused uniforms too: nothing was drawn
        assert torch.equal(v, before[k]) if torch.is_tensor(v) else repr(v) == repr(before[k]), k


@pytest.mark.parametrize("argv, message", [
    (["--algo", "bpql", "--lr", "1e300"], "the learning rate 1e+300 is too large"),
    (["--algo", "dqn", "--lr", "1e300"], "lr: DQN's network is float32, so its learning rate must be <= 3.402823e+38"),
])
def test_rnql_train_divergence_is_one_line_exit_2(argv, message, capsys, tmp_path):
    """rnql-train --algo bpql --lr 1e300 stops with one line naming the step and the cause (before: NaN
    Q-values, then a multinomial traceback); --algo dqn --lr 1e300 is refused first (before: an Adam
    overflow traceback)."""
    from torchrl_rnql.experiments.cli import train_main

    code, err = _fail(train_main, [*argv, "--max_train_steps", "100", "--num_hidden", "10", "--progress", "false",
                                   "--tensorboard", "false", "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert not list((tmp_path / "o").glob("*.pt"))  # no diverged module was written


# ---------------------------------------------------------------------------------------- clones
_LEARNERS = [("rnql", {}), ("bpql", {}), ("dqn", {}),
             ("rnql", dict(preset="robust", preset_options={"num_hidden": 16, "refit_every": 10, "capacity": 100}))]


def _make(algo, kw):
    from torchrl.data import Categorical

    from torchrl_rnql import make_learner

    base = dict(num_hidden=10, init_samples=8, dqn_cells=(8,)) if "preset" not in kw else {}
    return make_learner(algo, 4, Categorical(3), **base, **kw)


def _q(learner, x):
    from tensordict import TensorDict

    return learner.actor(TensorDict({"observation": x}, [x.shape[0]]))["action_value"].detach().clone()


def _clone(learner, how, algo, kw):
    import copy
    import pickle

    if how == "deepcopy":
        return copy.deepcopy(learner)
    if how == "pickle":
        return pickle.loads(pickle.dumps(learner))
    fresh = _make(algo, kw)  # state_dict round trip into a freshly built learner
    fresh.loss.load_state_dict(learner.loss.state_dict())
    fresh.updater.load_state_dict(learner.updater.state_dict())
    return fresh


@pytest.mark.parametrize("how", ["deepcopy", "pickle", "state_dict"])
@pytest.mark.parametrize("algo, kw", _LEARNERS, ids=["rnql", "bpql", "dqn", "robust"])
def test_a_cloned_learner_trains_independently(algo, kw, how):
    """copy.deepcopy, pickle and a state_dict round trip of a learner mid-training give a working,
    independent learner: its updates change its own actor's Q-values and not the original's (before:
    a deep copy's updates never reached clone.net or its actor)."""
    import torch

    torch.manual_seed(0)
    learner = _make(algo, kw)
    for _ in range(12):
        learner.updater.step(_transitions(4))
    x = torch.rand(5, 4)
    clone = _clone(learner, how, algo, kw)
    q_original, q_clone = _q(learner, x), _q(clone, x)
    assert torch.equal(q_original, q_clone)
    for _ in range(30):
        clone.updater.step(_transitions(4))
    assert not torch.equal(_q(clone, x), q_clone)
    assert torch.equal(_q(learner, x), q_original)
    for _ in range(5):  # and the original still trains
        learner.updater.step(_transitions(4))
    assert not torch.equal(_q(learner, x), q_original)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
@pytest.mark.parametrize("algo", ["rnql", "bpql", "dqn"])
def test_a_cloned_batched_learner_trains_independently(algo, how):
    """The same for make_batched_learner: a deep copy or a pickle round trip trains on its own."""
    import copy
    import pickle

    import torch

    from torchrl_rnql.batched import make_batched_learner

    torch.manual_seed(0)
    learner = make_batched_learner(algo, 4, 3, seeds=[0, 1], num_hidden=10, init_samples=4, dqn_cells=(8,),
                                   batch_size=2, replay_size=8)
    for _ in range(6):
        learner.updater.step(_transitions(2, dtype=torch.float64))
    clone = copy.deepcopy(learner) if how == "deepcopy" else pickle.loads(pickle.dumps(learner))
    x = torch.rand(2, 4, dtype=torch.float64)
    before, original = clone.net(x).detach().clone(), learner.net(x).detach().clone()
    for _ in range(20):
        clone.updater.step(_transitions(2, reward=5.0, dtype=torch.float64))
    assert not torch.equal(clone.net(x).detach(), before)
    assert torch.equal(learner.net(x).detach(), original)


# ---------------------------------------------------------------------------------- navigation
def test_navigate_drives_a_dqn_module(tmp_path, capsys):
    """rnql-navigate with a DQN module (a float32 torchrl MLP, as rnql-train --algo dqn saves it) as the
    avoidance module: each module reads observations in its own dtype (before: a Double-vs-Float traceback)."""
    import torch
    from torchrl.modules import MLP

    from torchrl_rnql.experiments.checkpoints import load_module, save_module, shipped_checkpoint

    shipped, _ = load_module(shipped_checkpoint("avoidance"))
    torch.manual_seed(0)
    mlp = MLP(in_features=shipped.in_features, out_features=shipped.num_actions, num_cells=[8, 8],
              activation_class=torch.nn.Tanh)
    path = save_module(tmp_path / "avoidance_dqn.pt", mlp, task="avoidance", algo="dqn", config={"algo": "dqn"})
    assert navigate_main(["--world", "simple", "--starts", "[nav_1]", "--max_steps", "20", "--avoidance", str(path),
                          "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| simple | default | nav_1 |" in out and (tmp_path / "navigate_simple.png").is_file()


# ---------------------------------------------------------------------------------------- worlds
@pytest.mark.parametrize("data, key", [
    ({"size": [1e300, 1e300], "starts": {"nav_1": {"x": 5e299, "y": 5e299}}}, "size[0]"),
    ({"size": [300, 2e6]}, "size[1]"),
    ({"size": [300, 300], "obstacles": [{"type": "circle", "center": [100, 100], "radius": 1e300}]},
     "obstacles[0].radius"),
    ({"size": [300, 300], "obstacles": [{"type": "rectangle", "center": [100, 100], "size": [10, 1e7]}]},
     "obstacles[0].size[1]"),
    ({"size": [300, 300], "obstacles": [{"type": "polygon", "vertices": [[0, 0], [1e9, 0], [0, 10]]}]},
     "obstacles[0].vertices[1][0]"),
    ({"size": [300, 300], "starts": {"nav_1": {"x": 100, "y": 100, "heading_deg": 1e300}}}, "starts.nav_1.heading_deg"),
])
def test_world_files_of_absurd_size_are_refused_naming_file_and_key(tmp_path, data, key):
    """A world whose sizes or coordinates exceed MAX_COORDINATE (1e6 map units) is refused with
    WorldFileError naming the file and the key (before: a 1e300 world loaded, and the robot could not
    move: its steps were absorbed by rounding)."""
    import rnql_envs
    from rnql_envs.world_file import MAX_COORDINATE, write_world_file

    path = tmp_path / "huge.yaml"
    write_world_file(data, path)
    with pytest.raises(rnql_envs.WorldFileError) as exc:
        rnql_envs.World.load(path)
    assert exc.value.source == str(path) and exc.value.field == key and f"{MAX_COORDINATE:g}" in str(exc.value)


def test_worlds_built_in_python_are_bounded_and_shipped_and_generated_worlds_pass():
    """World(...) built directly checks the same bound; every shipped world and the generators still pass."""
    import rnql_envs

    with pytest.raises(rnql_envs.WorldFileError, match=r"size\[0\]: must be finite, > 0 and <= 1e\+06"):
        rnql_envs.World(name="huge", width=1e300, height=300.0)
    for name in rnql_envs.available_worlds():
        rnql_envs.World.load(name)
    rnql_envs.World.random_obstacles(seed=0)
    rnql_envs.World.random_maze(seed=0)
