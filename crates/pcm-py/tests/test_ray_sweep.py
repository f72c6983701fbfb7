"""The Ray Tune sweep (issue 15): a local Ray with 2 CPUs runs examples/ray_sweep.py --tiny, a
2-trial sweep over seeds on tiny budgets, in Ray worker processes; the results come back."""

from __future__ import annotations

import importlib.util
import os
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("ray.tune")

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "ray_sweep.py"


def _example():
    spec = importlib.util.spec_from_file_location("ray_sweep_example", EXAMPLE)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_two_trial_sweep_on_local_ray(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import pcm.sweep

    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        grid = _example().main(["--tiny", "--seeds", "0", "1", "--storage", str(tmp_path)])
    finally:
        ray.shutdown()
    elapsed = time.perf_counter() - t0
    print(f"ray sweep: 2 trials in {elapsed:.1f} s")
    assert len(grid) == 2
    assert not grid.errors, grid.errors
    metrics = [r.metrics for r in grid]
    assert sorted(m["seed"] for m in metrics) == [0, 1]
    for m in metrics:
        v = m[pcm.sweep.METRIC]
        assert isinstance(v, float) and 0.0 <= v < 1000.0
        assert m["iterations"] == 2
        assert m["pid"] != os.getpid()  # ran in a Ray worker process
        assert Path(m["out"], "meta", "policy.safetensors").exists()
    # different seeds, different held-out results (the trials really ran)
    assert metrics[0][pcm.sweep.METRIC] != metrics[1][pcm.sweep.METRIC]
    out = capsys.readouterr().out
    assert "best: seed" in out
