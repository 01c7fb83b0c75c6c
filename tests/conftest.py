"""Test-wide settings (headless rendering, one torch thread) and the fixtures test files share."""
import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # pygame windows (render_mode="human") without a display
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
# one thread for the small networks and matrices of the tests, here and in every subprocess they start
# (commands, spawned workers, doc examples): on 2 cores, two BLAS threads per process only contend
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


# -- the batched pipeline's single-run loop, shared by tests/test_batched.py and test_batched_forgetting.py
@pytest.fixture
def batched_run():
    """``run(algo, seeds, covariance=None, steps=2000, active_fn=None, record=False, gamma=0.9,
    forgetting=1.0) -> (learner, exploration, transitions)``: the single-run loop with N learners on the
    avoidance task (policy, N env steps with autoreset, update, anneal); ``record`` keeps learner 0's
    transitions."""
    return _batched_run


@pytest.fixture
def replay_into():
    """``replay_into(single, transitions)``: feed a recorded batch-of-one run's transitions, one at a
    time, to a single learner's updater."""
    return _replay_into


def _batched_run(algo, seeds, covariance=None, steps=2000, active_fn=None, record=False, gamma=0.9, forgetting=1.0):
    import gymnasium
    import rnql_envs  # noqa: F401  (registers RNQL/*)
    from tensordict import TensorDict

    from torchrl_rnql.batched import BatchedBoltzmann, make_batched_learner

    n = len(seeds)
    envs = [gymnasium.make("RNQL/Avoidance-v0", world="simple", start="random") for _ in seeds]
    obs = torch.stack([torch.as_tensor(e.reset(seed=s)[0]) for e, s in zip(envs, seeds)])
    learner = make_batched_learner(algo, 5, 5, seeds, num_hidden=50, init_samples=100, alpha=1.0,
                                   covariance=covariance or "shared", gamma=gamma, lr=0.1,
                                   **(dict(forgetting=forgetting) if algo == "rnql" else {}))
    explore = BatchedBoltzmann(seeds, temperature=1.0, temperature_min=0.02, decay=0.998)
    transitions = []
    for t in range(steps):
        td = explore(learner.actor(TensorDict(observation=obs, batch_size=[n])))
        steps_ = [e.step(int(a)) for e, a in zip(envs, td["action"])]
        nxt = torch.stack([torch.as_tensor(s[0]) for s in steps_])
        reward = torch.tensor([float(s[1]) for s in steps_]).unsqueeze(-1)
        term = torch.tensor([bool(s[2]) for s in steps_]).unsqueeze(-1)
        done = term | torch.tensor([bool(s[3]) for s in steps_]).unsqueeze(-1)
        td["next"] = TensorDict(observation=nxt, reward=reward, terminated=term, done=done, batch_size=[n])
        if record:
            transitions.append(td[0].clone())
        active = None if active_fn is None else active_fn(t, learner)
        learner.updater.step(td, active)
        explore.step(1, active)
        obs = nxt.clone()
        for i in done.flatten().nonzero().flatten().tolist():
            obs[i] = torch.as_tensor(envs[i].reset()[0])
    return learner, explore, transitions


def _replay_into(single, transitions) -> None:
    for td in transitions:
        td = td.unsqueeze(0)
        for key in ("observation", ("next", "observation")):
            td[key] = td[key].to(torch.float64)  # the single learner's Q-values take the observation's dtype
        td.pop("action_value")
        single.updater.step(td)
