"""The paper's pipeline from Python, end to end: babble on the twin → train the LSTM surrogate
→ meta-train on the surrogate → adapt the meta-policy and a random one to the paper's task 1
→ evaluate both on the twin and on a stiffer twin (the transfer test) → read the logs.

    python examples/pipeline.py --out runs/py            # minutes on 2 cores
    python examples/pipeline.py --tiny --out /tmp/py     # seconds (CI)
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import pcm


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/py"))
    ap.add_argument("--tiny", action="store_true", help="tiny budgets (seconds; for CI)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.tiny:
        babble, train, meta = dict(samples=2000), dict(epochs=2, hidden=16), dict(
            iterations=2, meta_batch=2, trajectories=4, hidden=[16, 16], cg_iters=3, ls_steps=3
        )
        adapt = dict(updates=3, trajectories=4)
    else:
        babble, train, meta = dict(samples=21000), dict(epochs=30), dict(iterations=100)
        adapt = dict(updates=60)
    args.out.mkdir(parents=True, exist_ok=True)

    ds = pcm.babble(seed=args.seed, **babble)
    ds.save_csv(args.out / "babble.csv")
    print(f"babbled {len(ds)} samples; task box visited {100 * ds.metadata['coverage']['box_share']:.1f} %")

    def epoch(r: dict[str, Any]) -> None:
        print(f"  epoch {r['epoch']}/{r['epochs']}: val RMSE {r['val_rmse_mm']:.2f} mm")

    sur = pcm.Surrogate.train(ds, seed=args.seed, progress=epoch, **train)
    sur.save(args.out / "surrogate")

    def iteration(m: dict[str, Any]) -> None:
        print(f"  meta-iteration {m['iteration']}: post-adaptation distance {m['post_distance_mm']:.1f} mm")

    run = pcm.meta_train(sur, out=args.out / "meta", seed=args.seed, progress=iteration, **meta)

    results = {}
    for name, init in (("maml", run.policy), ("random", "random")):
        res = pcm.adapt(init, sur, pcm.PAPER_TASK_1, seed=args.seed, save=args.out / f"adapted-{name}", **adapt)
        on_twin = pcm.evaluate(res.policy, "twin", pcm.PAPER_TASK_1)
        stiff = pcm.evaluate(
            res.policy, pcm.Twin({"bending_stiffness_nm2": 6.5}), pcm.PAPER_TASK_1, allow_unreachable=True
        )
        results[name] = dict(
            surrogate_mm=res.max_abs_error_mm, twin_mm=on_twin.max_abs_error_mm, stiff_twin_mm=stiff.max_abs_error_mm
        )
        print(f"{name:>6}: max |error| {res.max_abs_error_mm:.2f} mm on the surrogate, "
              f"{on_twin.max_abs_error_mm:.2f} mm on the twin, {stiff.max_abs_error_mm:.2f} mm on a stiffer twin")
    log = pcm.read_log(run.log)
    print(f"meta-training log {run.log}: {len(log['/train/metrics']['log_time'])} iterations")
    return results


if __name__ == "__main__":
    main()
