"""Benchmark (not a test): wall time of `pcm.adapt` from Python against `pcm adapt` (the CLI) on
the same work — 60 updates × 20 trajectories from the random initialisation (6 → 256 → 256 → 6)
towards the paper's task 1 on the twin, the same seed.

    PCM_BIN=target/release/pcm python crates/pcm-py/examples/bench_adapt_vs_cli.py [--repeats 5]

Each repeat times one CLI process (start to exit: its adaptation, the final scene replay and the
MCAP log; `--json` so nothing is printed per update) and one `pcm.adapt` call, alternating, and
reports the medians and their ratio. Both report `wall_s`, the time inside `pcm_maml::adapt`,
too. The two must agree on the final error (the same Rust code).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time

import pcm


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--updates", type=int, default=60)
    args = ap.parse_args()
    exe = os.environ.get("PCM_BIN", "target/release/pcm")
    tmp = tempfile.mkdtemp()
    cli_t, py_t, cli_in, py_in = [], [], [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        out = subprocess.run(
            [exe, "adapt", "--init", "random", "--target", "0,80,740", "--updates",
             str(args.updates), "--seed", "0", "--json", "--log", os.path.join(tmp, "a.mcap")],
            check=True, capture_output=True, text=True,
        )
        cli_t.append(time.perf_counter() - t0)
        cli = json.loads(out.stdout)
        cli_in.append(cli["wall_s"])
        t0 = time.perf_counter()
        res = pcm.adapt("random", "twin", pcm.PAPER_TASK_1, updates=args.updates, seed=0)
        py_t.append(time.perf_counter() - t0)
        py_in.append(res.wall_s)
        assert res.final_error_mm.tolist() == cli["final_error_mm"], "not the same work"
    c, p = statistics.median(cli_t), statistics.median(py_t)
    print(f"CLI    pcm adapt : median {c:.3f} s (inside adapt {statistics.median(cli_in):.3f} s)")
    print(f"Python pcm.adapt : median {p:.3f} s (inside adapt {statistics.median(py_in):.3f} s)")
    print(f"ratio Python/CLI : {p / c:.3f}  ({args.repeats} repeats, {args.updates} updates)")


if __name__ == "__main__":
    main()
