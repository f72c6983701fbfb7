"""The pipeline from Python (issue 15): babble → surrogate → meta-train → adapt → save/load →
evaluate on a changed twin → read the MCAP log, in one process; and the same numbers as the CLI
on the same configuration (the same Rust code, not a second implementation)."""

from __future__ import annotations

import json
import pickle
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pcm
import pytest
from pcm_paths import pcm_bin

# Budgets small enough for a debug build on two cores.
TINY_META = dict(
    iterations=2,
    meta_batch=2,
    trajectories=4,
    hidden=[16, 16],
    cg_iters=3,
    ls_steps=3,
    seed=5,
)
TINY_ADAPT = dict(updates=3, trajectories=4, seed=2)


def test_whole_pipeline_in_one_process(tmp_path: Path) -> None:
    # 1. babbling on the twin
    seen: list[tuple[int, int]] = []
    ds = pcm.babble(samples=1500, seed=3, progress=lambda n, total: seen.append((n, total)))
    assert isinstance(ds, pcm.Dataset) and len(ds) == 1500
    assert ds.u.shape == (1500, 6) and ds.x.shape == (1500, 3) and ds.t.dtype == np.float64
    assert np.all(np.diff(ds.t) > 0) and ds.u.min() >= 0 and ds.u.max() <= 600
    assert seen[-1] == (1500, 1500) and seen[0] == (1000, 1500)
    assert ds.metadata["seed"] == 3 and ds.metadata["config"]["babble"]["samples"] == 1500
    # 2. a tiny surrogate, with per-epoch progress
    epochs: list[dict] = []
    sur = pcm.Surrogate.train(ds, epochs=2, hidden=8, progress=epochs.append)
    assert [e["epoch"] for e in epochs] == [1, 2]
    assert all(np.isfinite(e["val_rmse_mm"]) for e in epochs)
    assert sur.metadata["architecture"]["hidden_size"] == 8
    # 3. a few meta-iterations on the surrogate object itself
    its: list[dict] = []
    run = pcm.meta_train(sur, out=tmp_path / "meta", progress=its.append, **TINY_META)
    assert [m["iteration"] for m in its] == [0, 1] and run.metrics == its
    assert (tmp_path / "meta" / "policy.safetensors").exists() and run.log.exists()
    assert run.policy.hidden == [16, 16] and run.policy.metadata["iteration"] == 2
    # 4. adaptation on the twin towards the paper's task 1
    before = run.policy.mean(np.zeros(6, np.float32))
    res = pcm.adapt(run.policy, "twin", pcm.PAPER_TASK_1, **TINY_ADAPT)
    assert [r["update"] for r in res.records] == [0, 1, 2, 3]
    assert res.history("error_mm").shape == (4, 3)
    assert res.max_abs_error_mm == pytest.approx(np.abs(res.final_error_mm).max())
    np.testing.assert_array_equal(run.policy.mean(np.zeros(6, np.float32)), before)  # unchanged
    assert res.config["updates"] == 3 and res.config["alpha"] == run.policy.metadata["config"]["alpha"]
    # 5. save and load the adapted policy
    res.policy.save(tmp_path / "adapted")
    loaded = pcm.Policy.load(tmp_path / "adapted")
    obs = np.random.default_rng(0).random((5, 6), dtype=np.float32)
    np.testing.assert_array_equal(loaded.mean(obs), res.policy.mean(obs))
    # 6. evaluation: on the twin it adapted on, the same number as adapt's last record; on a
    #    stiffer twin another one
    same = pcm.evaluate(loaded, "twin", pcm.PAPER_TASK_1, seed=0)
    assert same.positions.shape == (10, 3)
    stiff = pcm.evaluate(
        loaded, pcm.Twin({"bending_stiffness_nm2": 6.5}), pcm.PAPER_TASK_1, allow_unreachable=True
    )
    assert stiff.max_abs_error_mm != pytest.approx(same.max_abs_error_mm, abs=1e-9)
    assert stiff.max_abs_error_mm == pytest.approx(np.abs(stiff.error_mm).max())
    # 7. the meta-training log
    log = pcm.read_log(run.log)
    m = log["/train/metrics"]
    assert len(m["log_time"]) == 2
    np.testing.assert_allclose(m["metrics.post_return"], run.history("post_return"))


def test_evaluate_matches_adapt_records() -> None:
    pol = pcm.adapt("random", "twin", pcm.PAPER_TASK_1, updates=1, trajectories=4, seed=4).policy
    # On a noise-free twin the episode does not depend on the seed: evaluate measures exactly
    # what adapt records for the policy it starts from (update 0).
    quiet = {"noise_mm": 0.0}
    res = pcm.adapt(pol, "twin", pcm.PAPER_TASK_1, updates=0, trajectories=4, seed=9, twin_config=quiet)
    ev = pcm.evaluate(pol, "twin", pcm.PAPER_TASK_1, seed=0, twin_config=quiet)
    assert ev.error_mm.tolist() == res.records[0]["error_mm"]
    assert ev.ret == res.records[0]["eval_return"]
    np.testing.assert_array_equal(ev.positions[-1] - np.asarray(pcm.PAPER_TASK_1), ev.error_mm)
    # with camera noise the seed matters, and the same seed gives the same episode
    a = pcm.evaluate(pol, "twin", pcm.PAPER_TASK_1, seed=1)
    b = pcm.evaluate(pol, "twin", pcm.PAPER_TASK_1, seed=1)
    c = pcm.evaluate(pol, "twin", pcm.PAPER_TASK_1, seed=2)
    np.testing.assert_array_equal(a.error_mm, b.error_mm)
    assert a.error_mm.tolist() != c.error_mm.tolist()


def test_dataset_csv_roundtrip_and_checks(tmp_path: Path) -> None:
    ds = pcm.babble(samples=50, seed=1)
    ds.save_csv(tmp_path / "d.csv")
    back = pcm.Dataset.load(tmp_path / "d.csv")
    # the CLI's CSV keeps 0.001 kPa / 0.001 mm
    np.testing.assert_allclose(back.u, ds.u, rtol=0, atol=5.1e-4)
    np.testing.assert_allclose(back.x, ds.x, rtol=0, atol=5.1e-4)
    assert np.abs(back.u - ds.u).max() > 0  # it did go through the file
    assert back.metadata["format"] == "csv"
    again = pickle.loads(pickle.dumps(ds))
    np.testing.assert_array_equal(again.x, ds.x)
    with pytest.raises(ValueError, match="u"):
        pcm.Dataset(ds.t, ds.u[:, :5], ds.x)
    bad = pcm.Dataset(ds.t[::-1].copy(), ds.u, ds.x)
    with pytest.raises(ValueError, match="t must increase"):
        pcm.Surrogate.train(bad, epochs=1, hidden=4)
    nan = pcm.Dataset(ds.t, ds.u, np.where(np.arange(50)[:, None] == 7, np.nan, ds.x))
    with pytest.raises(ValueError, match="row 7"):
        pcm.Surrogate.train(nan, epochs=1, hidden=4)
    with pytest.raises(FileNotFoundError, match="nope.csv"):
        pcm.Dataset.load(tmp_path / "nope.csv")
    # a path works as the dataset too
    sur = pcm.Surrogate.train(tmp_path / "d.csv", epochs=1, hidden=4)
    assert sur.metadata["architecture"]["hidden_size"] == 4


def test_bad_configs_name_the_field(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="samples"):
        pcm.babble(samples=0)
    with pytest.raises(ValueError, match="no_such_field"):
        pcm.babble(no_such_field=1)
    with pytest.raises(ValueError, match="epochs"):
        pcm.Surrogate.train(pcm.babble(samples=50), epochs=0)
    with pytest.raises(ValueError, match="meta_batch"):
        pcm.meta_train(out=tmp_path / "m", meta_batch="two")
    with pytest.raises(ValueError, match="lr"):
        pcm.adapt("random", "twin", pcm.PAPER_TASK_1, lr=-1.0)
    with pytest.raises(ValueError, match="updatez"):
        pcm.adapt("random", "twin", pcm.PAPER_TASK_1, updatez=3)
    with pytest.raises(ValueError, match="reach"):
        pcm.adapt("random", "twin", (0.0, 0.0, 100.0), updates=1)
    with pytest.raises(TypeError, match="dynamics"):
        pcm.adapt("random", 3.5, pcm.PAPER_TASK_1, updates=1)
    with pytest.raises(TypeError, match="policy"):
        pcm.adapt("randomly", "twin", pcm.PAPER_TASK_1, updates=1)
    with pytest.raises(ValueError, match="target"):
        pcm.adapt("random", "twin", (0.0, float("nan"), 740.0), updates=1)
    with pytest.raises(TypeError, match="progress"):
        pcm.adapt("random", "twin", pcm.PAPER_TASK_1, updates=1, progress=3)
    with pytest.raises(FileNotFoundError):
        pcm.meta_train(tmp_path / "no-surrogate", out=tmp_path / "m2", iterations=1)


def test_progress_false_stops_and_exceptions_propagate(tmp_path: Path) -> None:
    run = pcm.meta_train(out=tmp_path / "a", progress=lambda m: False, **{**TINY_META, "iterations": 5})
    assert len(run.metrics) == 1
    assert pcm.Policy.load(tmp_path / "a").metadata["iteration"] == 1  # checkpoint written
    # resume continues from the checkpoint
    more = pcm.meta_train(out=tmp_path / "a", resume=True, iterations=2)
    assert [m["iteration"] for m in more.metrics] == [1]
    with pytest.raises(FileExistsError, match="checkpoint"):
        pcm.meta_train(out=tmp_path / "a", **TINY_META)
    with pytest.raises(ValueError, match="resume"):
        pcm.meta_train(out=tmp_path / "a", resume=True, seed=3)

    class Boom(Exception):
        pass

    def boom(rec: dict) -> None:
        raise Boom(rec["update"])

    with pytest.raises(Boom):
        pcm.adapt("random", "twin", pcm.PAPER_TASK_1, progress=boom, **TINY_ADAPT)
    epochs: list[int] = []

    def two(r: dict) -> bool:
        epochs.append(r["epoch"])
        return r["epoch"] < 2

    sur = pcm.Surrogate.train(pcm.babble(samples=300), epochs=10, hidden=4, progress=two)
    assert epochs == [1, 2] and sur is not None


def test_results_and_configs_pickle(tmp_path: Path) -> None:
    run = pcm.meta_train(out=tmp_path / "m", **TINY_META)
    res = pcm.adapt(run.policy, "twin", pcm.PAPER_TASK_1, **TINY_ADAPT)
    for obj in (run, res, pcm.config.defaults("meta-train")):
        again = pickle.loads(pickle.dumps(obj))
        assert type(again) is type(obj)
    back = pickle.loads(pickle.dumps(res))
    obs = np.zeros(6, np.float32)
    np.testing.assert_array_equal(back.policy.mean(obs), res.policy.mean(obs))
    assert back.records == res.records


def test_gil_released_during_long_calls(tmp_path: Path) -> None:
    ticks = 0
    done = threading.Event()

    def work() -> None:
        try:
            pcm.adapt("random", "twin", pcm.PAPER_TASK_1, updates=150, trajectories=20, seed=1)
        finally:
            done.set()

    t = threading.Thread(target=work)
    start = time.perf_counter()
    t.start()
    while not done.is_set():
        ticks += 1
        time.sleep(0.001)
    t.join()
    elapsed = time.perf_counter() - start
    # The main thread kept running while the adaptation ran (it sleeps 1 ms per tick).
    assert elapsed > 0.1
    assert ticks > 0.3 * elapsed / 0.0011, (ticks, elapsed)


# ---- the same numbers as the CLI --------------------------------------------------------------


def _cli() -> Path:
    exe = pcm_bin()
    if exe is None or not exe.exists():
        pytest.skip("the pcm binary is not built (set PCM_BIN)")
    return exe


def test_babble_matches_cli_through_toml(tmp_path: Path) -> None:
    exe = _cli()
    cfg = {"seed": 11, "babble": {"samples": 300, "hold_max": 7}, "twin": {"noise_mm": 0.2}}
    pcm.config.save(cfg, tmp_path / "babble.toml", "babble")
    subprocess.run(
        [exe, "babble", "--config", tmp_path / "babble.toml", "--out", tmp_path / "cli.csv"],
        check=True,
        capture_output=True,
    )
    py = pcm.babble(config=pcm.config.load(tmp_path / "babble.toml", "babble"))
    assert len(py) == 300
    py.save_csv(tmp_path / "py.csv")
    assert (tmp_path / "py.csv").read_bytes() == (tmp_path / "cli.csv").read_bytes()


def test_meta_train_and_adapt_match_cli(tmp_path: Path) -> None:
    exe = _cli()
    pcm.config.save(TINY_META, tmp_path / "meta.toml", "meta-train")
    subprocess.run(
        [exe, "meta-train", "--config", tmp_path / "meta.toml", "--out", tmp_path / "cli", "--quiet"],
        check=True,
        capture_output=True,
    )
    py = pcm.meta_train(out=tmp_path / "py", config=pcm.config.load(tmp_path / "meta.toml", "meta-train"))
    cli_pol = pcm.Policy.load(tmp_path / "cli")
    obs = np.random.default_rng(1).random((8, 6), dtype=np.float32)
    np.testing.assert_array_equal(py.policy.mean(obs), cli_pol.mean(obs))
    np.testing.assert_array_equal(py.policy.log_std, cli_pol.log_std)

    pcm.config.save(TINY_ADAPT, tmp_path / "adapt.toml", "adapt")
    out = subprocess.run(
        [
            exe, "adapt", "--init", tmp_path / "cli", "--target", "0,80,740", "--json",
            "--config", tmp_path / "adapt.toml", "--log", tmp_path / "adapt.mcap",
            "--save", tmp_path / "cli-adapted",
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    cli_sum = json.loads(out.stdout)
    res = pcm.adapt(py.policy, "twin", pcm.PAPER_TASK_1, config=pcm.config.load(tmp_path / "adapt.toml", "adapt"))
    assert len(res.records) == len(cli_sum["records"]) == 4
    for a, b in zip(res.records, cli_sum["records"]):
        assert a["sampled_return"] == b["sampled_return"]
        assert a["error_mm"] == b["error_mm"]
    adapted = pcm.Policy.load(tmp_path / "cli-adapted")
    np.testing.assert_array_equal(res.policy.mean(obs), adapted.mean(obs))


def test_config_roundtrip_with_cli_toml(tmp_path: Path) -> None:
    for kind in pcm.config.KINDS:
        d = pcm.config.defaults(kind)
        assert pcm.config.from_toml(pcm.config.to_toml(d, kind), kind) == d
    a = pcm.config.check({"updates": 7, "optimizer": "sgd"}, "adapt")
    assert a["updates"] == 7 and a["optimizer"] == "sgd" and a["trajectories"] == 20
    text = pcm.config.to_toml(a, "adapt")
    assert "updates = 7" in text
    assert pcm.config.from_toml(text, "adapt") == a
    m = pcm.config.check({"env": {"horizon": 12}}, "meta-train")
    assert m["env"]["horizon"] == 12 and m["meta_batch"] == 20
    t = pcm.config.from_toml('preset = "paper"\n[train]\nepochs = 3\n', "train-dynamics")
    assert t["preset"] == "paper" and t["train"] == {"epochs": 3}
    with pytest.raises(ValueError, match="bogus"):
        pcm.config.from_toml("bogus = 1\n", "adapt")
    with pytest.raises(ValueError, match="kind"):
        pcm.config.defaults("nope")
    with pytest.raises(TypeError, match="dict"):
        pcm.config.check([1, 2], "adapt")
    # the plant files the repository ships (read by `--twin`/`twin:PLANT.toml`) parse as they are
    from dataclasses import dataclass

    from pcm_paths import REPO

    for plant in sorted((REPO / "arms").glob("*.toml")):
        cfg = pcm.config.load(plant, "twin")
        assert pcm.Twin(cfg).config == cfg

    @dataclass
    class Adapt:
        updates: int = 4
        lr: float = 0.01

    assert pcm.config.check(Adapt(), "adapt")["lr"] == 0.01


def test_pipeline_example_runs_on_tiny_budgets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "examples" / "pipeline.py"
    spec = importlib.util.spec_from_file_location("pipeline_example", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    results = mod.main(["--tiny", "--out", str(tmp_path)])
    assert set(results) == {"maml", "random"}
    for r in results.values():
        assert all(np.isfinite(v) and v >= 0 for v in r.values())
    assert (tmp_path / "adapted-maml" / "policy.safetensors").exists()
    assert pcm.Surrogate.load(tmp_path / "surrogate").metadata["architecture"]["hidden_size"] == 16
    assert "meta-training log" in capsys.readouterr().out
