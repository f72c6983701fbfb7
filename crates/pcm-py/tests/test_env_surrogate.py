"""The environments over the LSTM surrogate backend, and pcm.Surrogate used directly."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pcm


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("surrogate")
    pcm.Surrogate.untrained(hidden=16, seed=1).save(d)
    return d


def test_surrogate_loads_predicts_and_steps(model_dir: Path) -> None:
    s = pcm.Surrogate.load(model_dir)
    meta = s.metadata
    assert meta["architecture"]["hidden_size"] == 16
    assert meta["units"] == {"pressure": "kPa", "position": "mm", "time": "s"}
    assert s.dt == pytest.approx(0.1) and s.p_max == pytest.approx(600.0)
    x0 = s.reset()
    assert x0.shape == (3,) and np.all(np.isfinite(x0))
    u = np.full((5, 4, 6), 200.0)
    x = np.tile(x0, (5, 4, 1))
    pred = s.predict(u, x)
    assert pred.shape == (5, 3) and np.all(np.isfinite(pred))
    np.testing.assert_allclose(pred, pred[0:1].repeat(5, 0))  # same window, same prediction
    # Stepping from the settled rest state with a constant command matches predict on its window.
    s.reset()
    win_u = np.zeros((1, 4, 6))
    win_u[0, -1] = 200.0
    np.testing.assert_allclose(s.step(np.full(6, 200.0)), s.predict(win_u, np.tile(x0, (1, 4, 1)))[0], rtol=1e-6)
    with pytest.raises(ValueError):
        s.predict(np.zeros((5, 3, 6)), np.zeros((5, 4, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        s.step([np.nan] * 6)


def test_missing_or_corrupt_model_files_raise_clear_errors(tmp_path: Path, model_dir: Path) -> None:
    with pytest.raises(FileNotFoundError):
        pcm.Surrogate.load(tmp_path / "nothing")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "surrogate.json").write_text(json.dumps({"format": "x"}))
    (bad / "surrogate.safetensors").write_bytes(b"\x00" * 5)
    with pytest.raises(ValueError, match="surrogate"):
        pcm.Surrogate.load(bad)
    with pytest.raises(ValueError):
        pcm.ReachEnv(dynamics=bad)


def test_reach_env_on_the_surrogate_passes_check_env(model_dir: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = pcm.ReachEnv(dynamics=model_dir, obs_mode="pressures_position")
        check_env(env)
    obs, info = env.reset(seed=0)
    for t in range(1, 11):
        obs, r, term, trunc, info = env.step(np.full(6, 0.3, np.float32))
        assert np.isfinite(r) and trunc == (t == 10)


def test_vector_env_on_the_surrogate_equals_single_envs(model_dir: Path) -> None:
    n = 3
    venv = pcm.VecReachEnv(n, dynamics=str(model_dir), targets=[0.0, 80.0, 740.0])
    singles = [pcm.ReachEnv(dynamics=model_dir) for _ in range(n)]
    obs, _ = venv.reset(seed=0)
    for i, e in enumerate(singles):
        np.testing.assert_array_equal(obs[i], e.reset(seed=i)[0])
    acts = np.random.default_rng(0).uniform(-1, 1, (12, n, 6)).astype(np.float32)
    for a in acts:
        obs, r, _, trunc, info = venv.step(a)
        for i, e in enumerate(singles):
            if e._core.t == 10:  # next-step autoreset
                o, _ = e.reset()
                np.testing.assert_array_equal(obs[i], o)
                continue
            o, ri, *_ = e.step(a[i])
            np.testing.assert_allclose(obs[i], o, rtol=1e-6)
            assert r[i] == pytest.approx(ri, rel=1e-5, abs=1e-9)
