"""Batched DQN end to end: the package's pieces against torch.func.vmap gradients and TorchRL's replay buffer.

    python benchmarks/batched_dqn.py [--n 20] [--cells 64 64] [--batch 32] [--steps 400] [--rounds 3]

A training run of ``N`` DQN learners on RNQL/Avoidance-v0, the loop of ``train_batch`` without its
greedy checks: a ``SeededVectorEnv`` of ``N`` copies, the batched Q-values and ``BatchedBoltzmann``,
``step_and_maybe_reset`` and ``updater.step`` (one transition per learner, then one gradient step
per learner: sampling, loss, gradients, clipping, ``torch.optim.Adam``, target copy). Three
updaters, which differ in one piece each:

* package: ``BatchedDQNUpdater`` (gradients by autograd through ``baddbmm`` over the stacked
  parameters; one ring per learner in stacked tensors);
* vmap gradients: the gradients from ``torch.func.vmap(torch.func.grad_and_value(loss))`` over
  ``functional_call`` on one ``MLP`` (the parameters laid out as ``torch.func.stack_module_state``
  lays them out);
* TorchRL replay: one ``torchrl.data.ReplayBuffer(LazyTensorStorage(replay_size))`` per learner,
  sampled with the learner's own generator (the same indices as the rings: the run is the same
  bit for bit, which the script checks).

Trial-steps per second (``N * steps / seconds``, the fill of the first minibatch included), of wall
time and of the process's CPU time (``time.process_time``: what the run itself used, the better
figure on a machine other jobs share), rounds interleaved, one torch thread; the median of
``--rounds`` per variant, and package / variant.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torch.func import functional_call, grad_and_value, vmap
from torchrl.data import LazyTensorStorage, ReplayBuffer

import rnql_envs  # noqa: F401  (registers RNQL/*)
from torchrl_rnql.batched import BatchedBoltzmann, make_batched_learner
from torchrl_rnql.batched_dqn import BatchedDQNUpdater, seeded_mlp
from torchrl_rnql.vector_env import SeededVectorEnv


class VmapDQNUpdater(BatchedDQNUpdater):
    """The same updater with its gradients from ``vmap(grad_and_value(...))`` over ``functional_call``."""

    def __init__(self, net, **kwargs) -> None:
        super().__init__(net, **kwargs)
        base = seeded_mlp(net.in_features, net.num_actions, net.num_cells, 0).to("meta")
        names = [name for name, _ in base.named_parameters()]
        gamma = self.gamma_tensor

        def loss_one(params, targets, obs, action, reward, next_obs, terminated):
            q = functional_call(base, dict(zip(names, params)), (obs,))
            pred = q.gather(-1, action.unsqueeze(-1)).squeeze(-1)
            next_q = functional_call(base, dict(zip(names, targets)), (next_obs,)).amax(-1)
            y = reward + gamma * (~terminated).int() * next_q
            return torch.nn.functional.mse_loss(pred, y.detach())

        self._vgrad = vmap(grad_and_value(loss_one))

    def gradients(self, params, targets, obs, action, reward, next_obs, terminated):
        grads, loss = self._vgrad(list(params), list(targets), obs, action, reward, next_obs, terminated)
        return loss, list(grads)


class TorchRLReplayDQNUpdater(BatchedDQNUpdater):
    """The same updater with one TorchRL ``ReplayBuffer`` per learner instead of the stacked rings."""

    KEYS = ("observation", "next_observation", "action", "reward", "terminated")

    def __init__(self, net, **kwargs) -> None:
        super().__init__(net, **kwargs)
        self.buffers = [ReplayBuffer(storage=LazyTensorStorage(self.replay_size), batch_size=self.batch_size,
                                     generator=g) for g in self.generators]

    def _store(self, who, transition) -> None:
        for i in who.tolist():
            self.buffers[i].add(TensorDict({k: v[i] for k, v in zip(self.KEYS, transition)}))
        self.replay_count[who] = (self.replay_count[who] + 1).clamp_max(self.replay_size)

    def _sample(self, who):
        batch = torch.stack([self.buffers[i].sample() for i in who.tolist()])
        return [batch[k] for k in self.KEYS]


VARIANTS = {"package": BatchedDQNUpdater, "vmap gradients": VmapDQNUpdater, "TorchRL replay": TorchRLReplayDQNUpdater}


def train(updater_cls, n: int, steps: int, cells, batch: int) -> tuple[float, float, list[torch.Tensor]]:
    """A training run of ``n`` learners for ``steps`` steps: trial-steps per wall and per CPU second, final weights."""
    seeds = list(range(1000, 1000 + n))
    opts = dict(gamma=0.9, lr=1e-3, replay_size=10_000, batch_size=batch, target_update=500)
    t, cpu = time.perf_counter(), time.process_time()
    env = SeededVectorEnv("RNQL/Avoidance-v0", seeds, max_episode_steps=500, world="simple", start="random")
    learner = make_batched_learner("dqn", 5, 5, seeds, dqn_cells=cells, **opts)
    updater = updater_cls(learner.net, **opts)
    policy = TensorDictSequential(learner.actor, BatchedBoltzmann(seeds, temperature=1.0, decay=0.998))
    explore = policy[1]
    td = env.reset()
    for _ in range(steps):
        with torch.no_grad():
            td = policy(td)
        transition, td = env.step_and_maybe_reset(td)
        updater.step(transition)
        explore.step(1)
    env.close()
    wall, cpu = time.perf_counter() - t, time.process_time() - cpu
    return n * steps / wall, n * steps / cpu, [p.detach().clone() for p in learner.net.params]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=20)
    parser.add_argument("--cells", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rates, cpu_rates, weights = {name: [] for name in VARIANTS}, {name: [] for name in VARIANTS}, {}
    for _ in range(args.rounds):
        for name, cls in VARIANTS.items():
            rate, cpu_rate, weights[name] = train(cls, args.n, args.steps, args.cells, args.batch)
            rates[name].append(rate)
            cpu_rates[name].append(cpu_rate)
    same = all(torch.equal(a, b) for a, b in zip(weights["package"], weights["TorchRL replay"]))
    close = max(float((a - b).abs().max()) for a, b in zip(weights["package"], weights["vmap gradients"]))
    print(f"N = {args.n}, cells {args.cells}, minibatch {args.batch}, {args.steps} steps, {args.rounds} rounds; "
          f"TorchRL replay learns the same bit for bit: {same}; vmap gradients within {close:.1e}\n")
    print("| updater | trial-steps per CPU s (median) | each round | package / this "
          "| trial-steps per wall s (median) | package / this |")
    print("|---|---:|---|---:|---:|---:|")
    base, wall_base = statistics.median(cpu_rates["package"]), statistics.median(rates["package"])
    for name in VARIANTS:
        cpu, wall = statistics.median(cpu_rates[name]), statistics.median(rates[name])
        print(f"| {name} | {cpu:,.0f} | {', '.join(f'{v:,.0f}' for v in cpu_rates[name])} | {base / cpu:.2f}x "
              f"| {wall:,.0f} | {wall_base / wall:.2f}x |")


if __name__ == "__main__":
    main()
