#!/usr/bin/env python3
"""PyTorch reference for pcm-maml's speed figures (bench/results/maml.md).

Same policy (6 -> 256 -> 256 -> 6, tanh, Gaussian with a state-independent log-std), same sizes
(N = 200 samples per task, meta-batch 20), float32. Times, per call at N = 200: forward,
backward of the REINFORCE loss, Hessian-vector product (double backprop), Fisher-vector product
(Hessian of the mean KL by double backprop); and one second-order MAML-TRPO outer step at the
defaults (meta-gradient through one inner SGD step, 10 CG iterations on the meta-Fisher product
through the adaptation, step scaling, line search that re-adapts) on synthetic data.

Usage: python3 bench/torch_maml.py [--threads 2] [--reps 20]
Optional dev dependency: torch, numpy.
"""
import argparse
import math
import statistics
import time

import torch

OBS, ACT, HID, N, TASKS = 6, 6, 256, 200, 20
ALPHA, MAX_KL, CG_ITERS, DAMPING = 0.1, 0.01, 10, 1e-5


def init_params(gen):
    ps = []
    for i, o in [(OBS, HID), (HID, HID), (HID, ACT)]:
        b = math.sqrt(6.0 / (i + o))
        ps.append((torch.rand(o, i, generator=gen) * 2 - 1) * b)
        ps.append(torch.zeros(o))
    ps.append(torch.zeros(ACT))
    return [p.requires_grad_() for p in ps]


def mean_std(params, obs):
    w1, b1, w2, b2, w3, b3, ls = params
    h = torch.tanh(obs @ w1.T + b1)
    h = torch.tanh(h @ w2.T + b2)
    return h @ w3.T + b3, ls


def log_prob(params, obs, act):
    mu, ls = mean_std(params, obs)
    return (-((act - mu) ** 2) / (2 * torch.exp(2 * ls)) - ls).sum(-1) - 0.5 * ACT * math.log(2 * math.pi)


def inner_loss(params, d):
    return -(d["adv"] * log_prob(params, d["obs"], d["act"])).mean()


def kl(old_mu, old_ls, params, obs):
    mu, ls = mean_std(params, obs)
    return (ls - old_ls + (torch.exp(2 * old_ls) + (old_mu - mu) ** 2) / (2 * torch.exp(2 * ls)) - 0.5).sum(-1).mean()


def flat(xs):
    return torch.cat([x.reshape(-1) for x in xs])


def unflat(v, like):
    out, i = [], 0
    for p in like:
        out.append(v[i:i + p.numel()].view_as(p))
        i += p.numel()
    return out


def task_data(gen):
    return {
        "obs": torch.rand(N, OBS, generator=gen),
        "act": torch.randn(N, ACT, generator=gen),
        "adv": torch.randn(N, generator=gen),
    }


def timeit(f, reps):
    f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def adapt(params, d, create_graph):
    g = torch.autograd.grad(inner_loss(params, d), params, create_graph=create_graph)
    return [p - ALPHA * gi for p, gi in zip(params, g)]


def trpo_step(params, tasks):
    # Old (post-adaptation) policies and their log-probs on D'_i.
    olds = []
    for din, dout in tasks:
        ad = adapt(params, din, False)
        with torch.no_grad():
            mu, ls = mean_std(ad, dout["obs"])
            olp = log_prob(ad, dout["obs"], dout["act"])
        olds.append((mu, ls, olp))

    def surrogate(ps, need_graph):
        loss, kls = 0.0, 0.0
        for (din, dout), (omu, ols, olp) in zip(tasks, olds):
            ad = adapt(ps, din, need_graph)
            ratio = torch.exp(log_prob(ad, dout["obs"], dout["act"]) - olp)
            loss = loss - (ratio * dout["adv"]).mean()
            kls = kls + kl(omu, ols, ad, dout["obs"])
        return loss / len(tasks), kls / len(tasks)

    loss, _ = surrogate(params, True)
    g = flat(torch.autograd.grad(loss, params, retain_graph=True))

    def fvp(v):
        _, klv = surrogate(params, True)
        gk = flat(torch.autograd.grad(klv, params, create_graph=True))
        return flat(torch.autograd.grad((gk * v).sum(), params)) + DAMPING * v

    x = torch.zeros_like(g)
    r, p = g.clone(), g.clone()
    rr = r @ r
    for _ in range(CG_ITERS):
        fp = fvp(p)
        a = rr / (p @ fp)
        x += a * p
        r -= a * fp
        rr_new = r @ r
        p = r + (rr_new / rr) * p
        rr = rr_new
    shs = x @ fvp(x)
    step = torch.sqrt(2 * MAX_KL / shs) * x
    theta = flat(params).detach()
    with torch.no_grad():
        loss0 = loss.item()
    for k in range(15):
        cand = theta - (0.8 ** k) * step
        ps = [c.clone().requires_grad_() for c in unflat(cand, params)]
        l, kv = surrogate(ps, False)
        if l.item() < loss0 and kv.item() <= MAX_KL:
            return k + 1
    return 15


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    params = init_params(gen)
    d = task_data(gen)
    v = [torch.randn_like(p) for p in params]

    def fwd():
        with torch.no_grad():
            mean_std(params, d["obs"])

    def bwd():
        torch.autograd.grad(inner_loss(params, d), params)

    def hvp():
        g = torch.autograd.grad(inner_loss(params, d), params, create_graph=True)
        torch.autograd.grad(sum((gi * vi).sum() for gi, vi in zip(g, v)), params)

    with torch.no_grad():
        omu, ols = [t.detach() for t in mean_std(params, d["obs"])]

    def fvp():
        g = torch.autograd.grad(kl(omu, ols, params, d["obs"]), params, create_graph=True)
        torch.autograd.grad(sum((gi * vi).sum() for gi, vi in zip(g, v)), params)

    print(f"torch {torch.__version__}, {args.threads} threads, N = {N}, float32")
    for name, f in [("forward", fwd), ("backward", bwd), ("hvp", hvp), ("fvp", fvp)]:
        t = timeit(f, args.reps * 5)
        print(f"{name:10s} {t * 1e6:9.1f} us/call {t * 1e6 / N:7.3f} us/sample")
    tasks = [(task_data(gen), task_data(gen)) for _ in range(TASKS)]
    t = timeit(lambda: trpo_step(params, tasks), max(3, args.reps // 4))
    print(f"trpo_step  {t:9.3f} s  (meta-batch {TASKS}, second order, CG {CG_ITERS})")


if __name__ == "__main__":
    main()
