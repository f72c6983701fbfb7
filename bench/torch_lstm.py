#!/usr/bin/env python3
"""PyTorch reference for pcm's LSTM surrogate benchmarks (SPEC §12, bench/results/lstm.md).

Same work as pcm: one nn.LSTM layer of 200 units + nn.Linear(200, 3) over windows of 4 steps of
9 inputs (the NARX variant), trained with Adam on mini-batches of 32 for 30 epochs on the
windows of the training block (80 %) of a 21,000-sample dataset, and batched inference of B
windows per call (one environment step of B arms) at B = 1, 20, 64, 256.

    python bench/torch_lstm.py [--data FILE.csv] [--epochs 30] [--threads 2] [--json]

With --data (a `pcm babble` CSV) the windows are the real ones, normalised as pcm does and with
the increment x_{k+1} - x_k as target; without it, random data of the same size (the timings do
not depend on the values). "window-steps/s" = windows evaluated per second = B x calls/s.
"""

import argparse
import json
import time

import numpy as np
import torch

WINDOW = 4


def windows_from_csv(path):
    d = np.loadtxt(path, delimiter=",", skiprows=1)
    u, x = d[:, 1:7], d[:, 7:10]
    n_train = int(len(d) * 0.8)
    tu, tx = u[:n_train], x[:n_train]
    feats = np.concatenate([u, x], axis=1)
    tfeats = np.concatenate([tu, tx], axis=1)
    mean, std = tfeats.mean(0), tfeats.std(0)
    std[std < 1e-9] = 1.0
    dx = tx[1:] - tx[:-1]
    dmean, dstd = dx.mean(0), dx.std(0)
    dstd[dstd < 1e-9] = 1.0
    f = (feats - mean) / std

    def build(lo, hi):
        ks = np.arange(lo + WINDOW - 1, hi - 1)
        xs = np.stack([f[k - WINDOW + 1 : k + 1] for k in ks]).astype(np.float32)
        ys = ((x[ks + 1] - x[ks] - dmean) / dstd).astype(np.float32)
        return torch.from_numpy(xs), torch.from_numpy(ys)

    return build(0, n_train), build(n_train, len(d))


def random_windows(n_rows, seed=0):
    g = torch.Generator().manual_seed(seed)
    n_train = int(n_rows * 0.8)

    def make(n):
        return torch.randn(n, WINDOW, 9, generator=g), torch.randn(n, 3, generator=g)

    return make(n_train - WINDOW), make(n_rows - n_train - WINDOW)


class Surrogate(torch.nn.Module):
    def __init__(self, inputs=9, hidden=200):
        super().__init__()
        self.lstm = torch.nn.LSTM(inputs, hidden, batch_first=True)
        self.fc = torch.nn.Linear(hidden, 3)

    def forward(self, x):
        return self.fc(self.lstm(x)[0][:, -1])


def train(model, train_set, val_set, epochs, batch, lr, decay, every, seed):
    torch.manual_seed(seed)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=every, gamma=decay)
    xs, ys = train_set
    n = xs.shape[0]
    t0 = time.perf_counter()
    for _ in range(epochs):
        perm = torch.randperm(n)
        for i in range(0, n, batch):
            idx = perm[i : i + batch]
            opt.zero_grad(set_to_none=True)
            loss = torch.mean((model(xs[idx]) - ys[idx]) ** 2)
            loss.backward()
            opt.step()
        sched.step()
        with torch.inference_mode():
            vx, vy = val_set
            val = torch.sqrt(torch.mean((model(vx) - vy) ** 2)).item()
    return time.perf_counter() - t0, val


def inference_rate(model, b, seconds=1.0):
    x = torch.randn(b, WINDOW, 9)
    with torch.inference_mode():
        for _ in range(20):
            model(x)
        calls, t0 = 0, time.perf_counter()
        while True:
            for _ in range(20):
                model(x)
            calls += 20
            dt = time.perf_counter() - t0
            if dt >= seconds:
                return b * calls / dt


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="pcm babble CSV (default: random data of 21,000 rows)")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    train_set, val_set = windows_from_csv(args.data) if args.data else random_windows(21000)
    model = Surrogate()
    out = {"torch": torch.__version__, "threads": torch.get_num_threads()}
    if not args.skip_train:
        secs, val = train(model, train_set, val_set, args.epochs, args.batch, args.lr, 0.5, 10, 0)
        out.update(train_seconds=secs, epochs=args.epochs, train_windows=int(train_set[0].shape[0]),
                   val_rmse_normalised_target=val)
    out["inference_window_steps_per_s"] = {str(b): inference_rate(model, b) for b in (1, 20, 64, 256)}
    print(json.dumps(out, indent=None if args.json else 2))


if __name__ == "__main__":
    main()
