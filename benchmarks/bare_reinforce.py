"""The default training math as a bare PyTorch loop: no TorchRL, no TensorDict in the loop.

Reference for ``benchmarks/throughput.py``: the same world (environment id, fixed layout),
the same spawn law, the same :class:`keys_rl.nn.GCNPolicyNet`, REINFORCE with
reward-to-go, discount ``gamma`` and the leave-one-out batch-mean baseline per step, Adam
with the cosine learning-rate schedule — the defaults of ``conf/config.yaml`` — written as
plain tensor code. The logits of an episode are computed once with gradients
and reused for sampling (detached) and for the loss, so this is the cheapest honest way to
run the math (as the framework path does with ``EpisodeParamsCache(keep_graph=True)``). It
uses the same CPU-fast mask arithmetic as the framework (:mod:`keys_rl.masks`: weights
``exp(logits - max)`` times the mask instead of a masked softmax per step, the loss's
normalisers by ``bmm``), so the ratio measures TorchRL/TensorDict overhead, not kernels.

Run ``python benchmarks/bare_reinforce.py --episodes 6400`` to train on its own (the default config's settings).
"""

from __future__ import annotations

import argparse
import time

import torch

from keys_rl.masks import masked_exp, masked_sums, support_width
from keys_rl.nn import FastGCNPolicyNet, inverse_cdf_sample
from keys_rl.world import Ontology, class_vectors, WorldConfig, environment
from keys_rl.compute.process import keep_freed_memory


def config_settings(cfg) -> dict:
    """The keyword arguments of :func:`bare_train` that a composed ``conf/config.yaml`` sets (one place: the config)."""
    tc = cfg.train
    return {"batch_size": int(tc.batch_size), "lr": float(tc.lr), "gamma": float(cfg.train.gamma),
            "env_id": int(cfg.env.id), "seed": int(cfg.seed), "budget": int(cfg.env.budget),
            "lr_min": float(tc.lr_min) if tc.lr_schedule == "cosine" else None}


def bare_train(episodes: int, *, batch_size: int, lr: float, gamma: float, env_id: int, seed: int, budget: int,
               lr_min: float | None, world: WorldConfig | None = None) -> dict:
    """Trains one agent; ``lr_min``: cosine annealing from ``lr`` to it over the run (None: constant ``lr``).

    Pass the default config's settings with ``**config_settings(cfg)``.
    """
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    onto = Ontology.load("paper")
    world = world or WorldConfig()
    layouts, models = environment(env_id, world, onto)
    cls, pose = layouts["node_class"][0], layouts["pose_mask"][0]
    edges, emask = layouts["edge_index"][0], layouts["edge_mask"][0]
    targets = onto.target_ids("seen")
    N, B, T = cls.numel(), batch_size, budget
    width = support_width(pose[None])  # the sampler's columns (poses come first), as the framework's
    # landmark -> pose visibility pairs and per-(target, landmark) spawn probabilities
    src, dst = edges
    vis = emask & (pose[src] != pose[dst])
    lm, ps = torch.where(pose[src], dst, src)[vis], torch.where(pose[src], src, dst)[vis]
    prob = models[0][targets][:, torch.where(pose, 0, cls)]  # [Tt, N]
    p_present = -torch.expm1(torch.log1p(-prob).sum(-1))
    net = FastGCNPolicyNet(class_vectors(list(onto.classes)))
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    updates = -(-episodes // batch_size)
    schedule = None if lr_min is None else torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=updates, eta_min=lr_min)
    rows = torch.arange(B)
    successes, steps_sum, t0 = 0, 0, time.perf_counter()
    for _ in range(updates):
        # reset: which targets are present, the target, its objects (>= 1 instance), found poses
        present = torch.rand(B, len(targets), generator=gen) < p_present
        while not present.any(1).all():
            bad = ~present.any(1)
            present[bad] = torch.rand(int(bad.sum()), len(targets), generator=gen) < p_present
        choice = torch.rand(present.shape, generator=gen).masked_fill_(~present, -1).argmax(1)
        spawned = torch.rand(B, N, generator=gen) < prob[choice]
        while not spawned.any(1).all():
            bad = ~spawned.any(1)
            spawned[bad] = torch.rand(int(bad.sum()), N, generator=gen) < prob[choice[bad]]
        found = torch.zeros(B, N, dtype=torch.bool).index_put_((rows[:, None].expand(B, lm.numel()), ps.expand(B, -1)),
                                                              spawned[:, lm], accumulate=True)
        target = targets[choice]
        # one episode per row; logits once per episode (the map and target do not change)
        logits = net(cls.expand(B, N), edges.expand(B, 2, -1), emask.expand(B, -1), target, pose.expand(B, N))
        mask = pose.expand(B, N).clone()
        alive = torch.ones(B, dtype=torch.bool)
        masks, actions, rewards, valid = [], [], [], []
        with torch.no_grad():
            # exp(logits - max) on the poses, up to the last pose column (as the framework's sampler)
            weights = masked_exp(logits.detach(), mask)[0][:, :width].contiguous()
            u = torch.rand(T, B, 1)  # the wave's uniform numbers at once (as keys_rl.nn.WaveUniforms)
            for t in range(T):
                # inverse-CDF draw (as keys_rl.nn.InverseCDFMaskedCategorical; multinomial is ~25x slower)
                a = inverse_cdf_sample(weights * mask[:, :width].view(torch.uint8), lambda *_, t=t: u[t])
                hit = found[rows, a]
                masks.append(mask.clone()), actions.append(a), rewards.append((hit & alive).float()), valid.append(alive)
                mask[rows, a] = False
                alive = alive & ~hit
                if not alive.any():
                    break
        valid = torch.stack(valid, 1)
        reward = torch.stack(rewards, 1)
        G = torch.zeros_like(reward)
        acc = torch.zeros(B)
        for t in range(reward.shape[1] - 1, -1, -1):
            acc = reward[:, t] + gamma * acc
            G[:, t] = acc
        G = G * valid
        n, total = valid.sum(0, keepdim=True), G.sum(0, keepdim=True)
        others, count = torch.where(valid, total - G, total), torch.where(valid, n - 1, n)
        adv = G - torch.where(count > 0, others / count.clamp_min(1), 0.0)
        w, top = masked_exp(logits, pose.expand(B, N))
        logp = (logits - top).gather(-1, torch.stack(actions, 1)) - masked_sums(torch.stack(masks, 1), w[..., None]).squeeze(-1).log()
        loss = -(adv[valid] * logp[valid]).sum() / B
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if schedule is not None:
            schedule.step()
        ok = (reward > 0).any(1)
        successes += int(ok.sum())
        steps_sum += int(valid.sum(1)[ok].sum())
    seconds = time.perf_counter() - t0
    done = updates * B
    return {"episodes": done, "seconds": seconds, "episodes_per_second": done / seconds,
            "train_success": successes / done, "train_steps": steps_sum / max(successes, 1)}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=6400)
    ap.add_argument("--batch-size", type=int, default=None, help="default: the config's train.batch_size")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    from throughput import compose

    torch.set_num_threads(args.threads)
    keep_freed_memory()  # as keys_rl.train does by default
    overrides = [] if args.batch_size is None else [f"train.batch_size={args.batch_size}"]
    print(bare_train(args.episodes, **config_settings(compose(overrides))))
