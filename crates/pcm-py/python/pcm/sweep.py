"""Sweeps over seeds and hyperparameters of meta-training and adaptation on Ray Tune, with
held-out evaluation as the metric (needs the ``ray`` extra: ``pip install "pcm[ray]"``).

One trial (`trial`, plain Python, no Ray) meta-trains a policy on its dynamics, then adapts it
to ``heldout`` targets drawn from p(T) with a fixed seed (the same targets in every trial) and
reports the median and 90th percentile of the final max-abs error over them (SPEC §8), plus the
same for a random initialisation if ``baseline`` is set. `run_sweep` runs trials as Ray Tune
function trainables; the same script runs on the local machine (``ray.init(num_cpus=N)``) and
on a cluster (``RAY_ADDRESS=ray://head:10001`` or ``ray.init(address="auto")`` on a node of
it): Ray decides where the trials go.

>>> import ray, pcm.sweep as sw
>>> ray.init(num_cpus=2)
>>> space = sw.tiny_space(seeds=[0, 1])                     # or your own param_space
>>> grid = sw.run_sweep(space, storage_path="/tmp/pcm-sweeps")
>>> grid.get_best_result().metrics["heldout_max_abs_mm_median"]

A trial's ``config`` (every key optional):

- ``seed``: the seed of meta-training and adaptation (default 0);
- ``dynamics``: ``"twin"`` (default), ``"twin:PLANT.toml"`` or a surrogate directory (a path
  every Ray node can read);
- ``meta``: fields of the ``"meta-train"`` configuration (`pcm.config`), e.g.
  ``{"iterations": 100, "meta_batch": 20}``;
- ``adapt``: fields of the ``"adapt"`` configuration, e.g. ``{"updates": 60, "lr": 1e-3}``;
- ``heldout``: number of held-out targets (default 8), ``heldout_seed`` (default 12345);
- ``eval_twin``: a twin configuration dict; when given, every adapted policy is also
  evaluated on that twin (the transfer gap: ``transfer_max_abs_mm_median``);
- ``baseline``: also adapt a random initialisation (``random_max_abs_mm_median``);
- ``threads``: worker threads of the native code in the trial (default: the trial's CPUs).
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["METRIC", "require_ray", "run_sweep", "tiny_space", "trainable", "trial"]

METRIC = "heldout_max_abs_mm_median"
"""The metric `run_sweep` minimises: median final max-abs error (mm) over the held-out
targets after adaptation."""


def require_ray() -> Any:
    """Import ``ray.tune``, or raise an ``ImportError`` that says how to install it."""
    try:
        import ray  # noqa: F401
        from ray import tune
    except ImportError as e:
        raise ImportError(
            "pcm.sweep needs Ray Tune: pip install 'pcm[ray]' (or pip install 'ray[tune]')"
        ) from e
    return tune


def _summary(values: list[float], prefix: str) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    return {
        f"{prefix}_median": float(np.median(a)),
        f"{prefix}_p90": float(np.percentile(a, 90)),
        f"{prefix}_max": float(a.max()),
    }


def trial(config: Mapping[str, Any], out: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Run one trial (no Ray needed) and return its metrics: meta-train into ``out`` (a fresh
    temporary directory if ``None``), adapt to the held-out targets, evaluate.

    Returned keys: ``heldout_max_abs_mm_median``/``_p90``/``_max`` and
    ``heldout_euclidean_mm_median`` (adapted meta-policy), ``heldout_updates_to_3mm_median``
    (NaN when fewer than half reach 3 mm), ``meta_post_distance_mm`` (the last meta-iteration),
    ``meta_seconds``, ``adapt_seconds``, ``iterations``, ``seed``, ``out``, and with
    ``eval_twin``/``baseline`` the ``transfer_*``/``random_*`` counterparts.
    """
    import time

    import pcm

    cfg = dict(config)
    seed = int(cfg.get("seed", 0))
    dynamics = cfg.get("dynamics", "twin")
    meta = dict(cfg.get("meta", {}))
    meta.setdefault("seed", seed)
    adapt_cfg = dict(cfg.get("adapt", {}))
    adapt_cfg.setdefault("seed", seed)
    n_heldout = int(cfg.get("heldout", 8))
    if n_heldout < 1:
        raise ValueError(f"heldout = {n_heldout}: expected at least one held-out target")
    out_dir = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="pcm-trial-"))

    t0 = time.perf_counter()
    run = pcm.meta_train(dynamics, out=out_dir / "meta", **meta)
    meta_s = time.perf_counter() - t0

    targets = pcm.TaskDistribution().sample(n_heldout, seed=int(cfg.get("heldout_seed", 12345)))
    eval_twin = cfg.get("eval_twin")
    twin = pcm.Twin(eval_twin) if eval_twin is not None else None
    errs, eucl, to3, transfer, rand_errs = [], [], [], [], []
    t1 = time.perf_counter()
    for target in targets:
        res = pcm.adapt(run.policy, dynamics, target, **adapt_cfg)
        errs.append(res.max_abs_error_mm)
        eucl.append(res.euclidean_error_mm)
        to3.append(math.inf if res.updates_to_3mm is None else res.updates_to_3mm)
        if twin is not None:
            ev = pcm.evaluate(res.policy, twin, target, allow_unreachable=True)
            transfer.append(ev.max_abs_error_mm)
        if cfg.get("baseline"):
            rnd = pcm.adapt("random", dynamics, target, **adapt_cfg)
            rand_errs.append(rnd.max_abs_error_mm)
    adapt_s = time.perf_counter() - t1

    med3 = float(np.median(to3))
    result: dict[str, Any] = {
        **_summary(errs, "heldout_max_abs_mm"),
        "heldout_euclidean_mm_median": float(np.median(eucl)),
        "heldout_updates_to_3mm_median": med3 if math.isfinite(med3) else float("nan"),
        "meta_post_distance_mm": float(run.metrics[-1]["post_distance_mm"])
        if run.metrics
        else float("nan"),
        "meta_seconds": meta_s,
        "adapt_seconds": adapt_s,
        "iterations": len(run.metrics),
        "seed": seed,
        "out": str(out_dir),
        "pid": os.getpid(),
    }
    if transfer:
        result.update(_summary(transfer, "transfer_max_abs_mm"))
    if rand_errs:
        result.update(_summary(rand_errs, "random_max_abs_mm"))
    return result


def trainable(config: dict[str, Any]) -> None:
    """The Ray Tune function trainable of one `trial`: output in the trial's directory, the
    native worker threads limited to the trial's CPUs, the metrics reported once."""
    tune = require_ray()
    threads = config.get("threads")
    if threads is None:
        try:
            import ray

            ids = ray.get_runtime_context().get_assigned_resources()
            threads = max(1, int(ids.get("CPU", 1)))
        except Exception:
            threads = 1
    # Read by rayon when the native pool starts (the first parallel call in this process).
    os.environ.setdefault("RAYON_NUM_THREADS", str(threads))
    try:
        out = tune.get_context().get_trial_dir()
    except Exception:
        out = None
    if out is None:
        out = tempfile.mkdtemp(prefix="pcm-trial-")
    tune.report(trial(config, out=out))


def tiny_space(seeds: Any = (0, 1)) -> dict[str, Any]:
    """A param space small enough for a test or a first look: a grid over ``seeds``, a random
    inner step size α, tiny meta-training and adaptation budgets, two held-out targets."""
    tune = require_ray()
    return {
        "seed": tune.grid_search(list(seeds)),
        "meta": {
            "iterations": 2,
            "meta_batch": 2,
            "trajectories": 4,
            "hidden": [16, 16],
            "cg_iters": 3,
            "ls_steps": 3,
            "alpha": tune.uniform(0.05, 0.2),
        },
        "adapt": {"updates": 3, "trajectories": 4},
        "heldout": 2,
        "threads": 1,
    }


def run_sweep(
    param_space: Mapping[str, Any],
    *,
    num_samples: int = 1,
    metric: str = METRIC,
    mode: str = "min",
    cpus_per_trial: float = 1,
    max_concurrent_trials: int | None = None,
    storage_path: str | os.PathLike[str] | None = None,
    name: str | None = None,
) -> Any:
    """Run a Ray Tune sweep of `trainable` over ``param_space`` and return its
    ``ray.tune.ResultGrid``. Connects to Ray if ``ray.init`` was not called (``RAY_ADDRESS``
    picks a cluster, as for any Ray script). ``storage_path``: where Tune keeps the trials (on
    a cluster: a path or URI every node reaches)."""
    tune = require_ray()
    import ray

    if not ray.is_initialized():
        ray.init()
    run_config_kwargs: dict[str, Any] = {"name": name}
    if storage_path is not None:
        run_config_kwargs["storage_path"] = os.fspath(Path(storage_path).resolve())
    tuner = tune.Tuner(
        tune.with_resources(trainable, {"cpu": cpus_per_trial}),
        param_space=dict(param_space),
        tune_config=tune.TuneConfig(
            metric=metric,
            mode=mode,
            num_samples=num_samples,
            max_concurrent_trials=max_concurrent_trials,
        ),
        run_config=tune.RunConfig(**run_config_kwargs),
    )
    return tuner.fit()
