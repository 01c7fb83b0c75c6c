"""Batched DQN: explicit batched products against torch.func.vmap over functional_call, and one TorchRL DQN.

    python benchmarks/batched_dqn.py [--n 20] [--cells 64 64] [--batch 32] [--rounds 5] [--steps 200]

``BatchedDQNUpdater.update`` (one transition per learner, then one gradient step per learner:
sampling, loss, gradients, clipping, Adam, target copy) at ``N`` learners, obs 5, actions 5, with
its gradients computed two ways:

* explicit: ``baddbmm`` through the stacked parameters, autograd on the sum of the learners' losses
  (what the package uses);
* vmap: ``torch.func.vmap(torch.func.grad_and_value(loss))`` over ``functional_call`` on one MLP
  (the parameters laid out as ``torch.func.stack_module_state`` lays them out).

Both feed the same clip and Adam code, so the difference is the gradient (also timed alone, on
one stacked minibatch). For scale, one TorchRL
DQN step (DQNLoss(delay_value=True) on an MLP, Adam, clip_grad_norm_, HardUpdate) on one minibatch.
The fastest of ``--rounds`` interleaved rounds of ``--steps`` steps, one torch thread.
"""
from __future__ import annotations

import argparse
import time

import torch
from tensordict import TensorDict
from torch.func import functional_call, grad_and_value, vmap
from torchrl.data import Categorical
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss, HardUpdate

from torchrl_rnql.batched import make_batched_learner
from torchrl_rnql.batched_dqn import BatchedDQNUpdater, seeded_mlp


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


def _transitions(n: int, steps: int, g: torch.Generator):
    return [(torch.randn(n, 5, generator=g), torch.randint(0, 5, (n,), generator=g), torch.randn(n, generator=g),
             torch.randn(n, 5, generator=g), torch.rand(n, generator=g) < 0.05) for _ in range(steps)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=20)
    parser.add_argument("--cells", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    opts = dict(gamma=0.9, lr=1e-3, replay_size=1000, batch_size=args.batch, target_update=100)
    learners = {}
    for name, cls in (("explicit", BatchedDQNUpdater), ("vmap", VmapDQNUpdater)):
        learner = make_batched_learner("dqn", 5, 5, list(range(args.n)), dqn_cells=args.cells, **opts)
        learner.updater = cls(learner.net, **opts)
        for t in _transitions(args.n, args.batch, g):  # fill past batch_size: every later step learns
            learner.updater.update(*t)
        learners[name] = learner
    # the two gradients agree
    upd = learners["explicit"].updater
    x = _transitions(args.n, args.batch, g)
    mb = [torch.stack([t[j] for t in x], 1) for j in range(5)]
    params, targets = [p.detach() for p in learners["explicit"].net.params], upd._stacked("target")
    (l1, g1), (l2, g2) = (u.gradients(params, targets, *mb) for u in (upd, learners["vmap"].updater))
    diff = max(float((a - b).abs().max()) for a, b in zip(g1 + [l1], g2 + [l2]))

    mlp = seeded_mlp(5, 5, args.cells, 0)
    loss = DQNLoss(QValueActor(mlp, spec=Categorical(5), in_keys=["observation"]), delay_value=True,
                   action_space=Categorical(5))
    loss.make_value_estimator(gamma=0.9)
    optim, hard = torch.optim.Adam(loss.parameters(), lr=1e-3), HardUpdate(loss, value_network_update_interval=100)
    B = args.batch
    batch = TensorDict(observation=torch.randn(B, 5), action=torch.randint(0, 5, (B,)),
                       next=TensorDict(observation=torch.randn(B, 5), reward=torch.randn(B, 1),
                                       terminated=torch.zeros(B, 1, dtype=torch.bool),
                                       done=torch.zeros(B, 1, dtype=torch.bool), batch_size=[B]), batch_size=[B])

    def single_step(_):
        optim.zero_grad()
        loss(batch)["loss"].backward()
        torch.nn.utils.clip_grad_norm_(list(loss.parameters()), 10.0)
        optim.step()
        hard.step()

    work = {name: (lambda t, u=lr.updater: u.update(*t)) for name, lr in learners.items()}
    for name, lr in learners.items():
        work[f"{name}, gradients only"] = lambda t, u=lr.updater: u.gradients(params, targets, *mb)
    work["single TorchRL DQN"] = single_step
    best = {name: float("inf") for name in work}
    for _ in range(args.rounds):
        data = _transitions(args.n, args.steps, g)
        for name, step in work.items():
            t0 = time.perf_counter()
            for t in data:
                step(t)
            best[name] = min(best[name], (time.perf_counter() - t0) / args.steps * 1e6)
    print(f"N = {args.n}, cells {args.cells}, minibatch {B}; gradients agree within {diff:.1e}\n")
    print("| variant | us per step | us per learner-step |")
    print("|---|---:|---:|")
    for name, us in best.items():
        per = us if name.startswith("single") else us / args.n
        print(f"| {name} | {us:,.0f} | {per:,.1f} |")


if __name__ == "__main__":
    main()
