"""PyTorch's CPU time for the gradient `gridnav bench` reports as grad/s.

The same computation as one minibatch of gridnav's `ppo` update: an actor
(obs -> h -> h -> 4 logits) and a critic (obs -> h -> h -> 1) with ReLU, the
clipped surrogate with advantage normalisation and an entropy bonus, and the
value loss, forward and backward over a minibatch of random samples. Prints
one JSON object: samples/s (median of --reps), the threads, torch's version.

    python scripts/bench_torch_grad.py --hidden 32 --minibatch 65536 --threads 2

Compare with `gridnav bench --backend cpu`'s grad/s on the same machine, back
to back (docs/performance.md).
"""

import argparse
import json
import statistics
import time

import torch
from torch import nn


def mlp(obs, hidden, out):
    return nn.Sequential(
        nn.Linear(obs, hidden), nn.ReLU(),
        nn.Linear(hidden, hidden), nn.ReLU(),
        nn.Linear(hidden, out),
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hidden", type=int, default=32)
    ap.add_argument("--obs", type=int, default=12)
    ap.add_argument("--minibatch", type=int, default=65536)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=20)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    actor, critic = mlp(a.obs, a.hidden, 4), mlp(a.obs, a.hidden, 1)
    n = a.minibatch
    obs = torch.rand(n, a.obs)
    actions = torch.randint(0, 4, (n,))
    old_logp = torch.rand(n) * -2.0 - 0.5
    adv = torch.randn(n)
    ret = torch.randn(n)
    clip, ent_coef, vf_coef = 0.2, 0.01, 0.5

    def step():
        for p in list(actor.parameters()) + list(critic.parameters()):
            p.grad = None
        logits = actor(obs)
        logp_all = torch.log_softmax(logits, dim=1)
        logp = logp_all.gather(1, actions[:, None]).squeeze(1)
        entropy = -(logp_all.exp() * logp_all).sum(1)
        ratio = (logp - old_logp).exp()
        a_n = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg = torch.max(-a_n * ratio, -a_n * ratio.clamp(1 - clip, 1 + clip)).mean()
        v = critic(obs).squeeze(1)
        v_loss = 0.5 * ((v - ret) ** 2).mean()
        loss = pg - ent_coef * entropy.mean() + vf_coef * v_loss
        loss.backward()

    for _ in range(3):
        step()
    times = []
    for _ in range(a.reps):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    med = statistics.median(times)
    print(json.dumps({
        "torch": torch.__version__,
        "threads": a.threads,
        "hidden": [a.hidden, a.hidden],
        "minibatch": n,
        "samples_per_s": n / med,
        "min_s": min(times),
        "median_s": med,
    }))


if __name__ == "__main__":
    main()
