"""A Ray Tune sweep over seeds and hyperparameters of meta-training and adaptation, with the
held-out final error as the metric (pcm.sweep).

Local, two CPUs:          python examples/ray_sweep.py --num-cpus 2
A cluster (any Ray one):  RAY_ADDRESS=ray://head:10001 python examples/ray_sweep.py
CI (tiny budgets):        python examples/ray_sweep.py --tiny --num-cpus 2

Needs `pip install "pcm[ray]"`. On a cluster every node needs the pcm package installed (a
runtime_env or the cluster image) and `--storage` must be a path or URI all nodes reach.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any


def space(tiny: bool, seeds: list[int]) -> dict[str, Any]:
    """The sweep's param space: a grid over seeds and the inner step size α, a random
    adaptation learning rate."""
    from ray import tune

    import pcm.sweep

    if tiny:
        return pcm.sweep.tiny_space(seeds)
    return {
        "seed": tune.grid_search(seeds),
        "meta": {"iterations": 100, "alpha": tune.grid_search([0.05, 0.1])},
        "adapt": {"updates": 60, "lr": tune.loguniform(3e-4, 3e-3)},
        "heldout": 8,
        "baseline": False,
    }


def main(argv: list[str] | None = None) -> Any:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--tiny", action="store_true", help="tiny budgets (seconds; for CI)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--num-samples", type=int, default=1, help="samples of the random axes")
    ap.add_argument("--num-cpus", type=int, default=None,
                    help="start a local Ray with this many CPUs (ignored with RAY_ADDRESS)")
    ap.add_argument("--cpus-per-trial", type=float, default=1)
    ap.add_argument("--storage", default=None, help="where Ray Tune keeps the trials")
    args = ap.parse_args(argv)

    import ray

    import pcm.sweep

    if not ray.is_initialized():
        if os.environ.get("RAY_ADDRESS"):
            ray.init()  # the cluster RAY_ADDRESS names
        else:
            ray.init(num_cpus=args.num_cpus)
    grid = pcm.sweep.run_sweep(
        space(args.tiny, args.seeds),
        num_samples=args.num_samples,
        cpus_per_trial=args.cpus_per_trial,
        storage_path=args.storage,
        name="pcm-tiny" if args.tiny else "pcm-sweep",
    )
    metric = pcm.sweep.METRIC
    for r in grid:
        if r.error:
            print(f"trial failed: {r.error}", file=sys.stderr)
            continue
        m = r.metrics
        print(f"seed {m['seed']}  alpha {r.config['meta'].get('alpha', '-')}  "
              f"{metric} {m[metric]:.2f} mm  (p90 {m['heldout_max_abs_mm_p90']:.2f} mm)")
    best = grid.get_best_result()
    print(f"best: seed {best.metrics['seed']}, {metric} {best.metrics[metric]:.2f} mm")
    return grid


if __name__ == "__main__":
    main()
