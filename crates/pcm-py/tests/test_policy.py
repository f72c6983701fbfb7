"""`pcm.Policy` (policies written by `pcm meta-train` / `pcm adapt --save`) and pickling of the
native objects, including the user story: load ``policy.safetensors`` from ``pcm meta-train`` in
Python and run it on a twin with other parameters.

The policy comes from the `pcm` binary (``PCM_BIN``, else target/{release,debug}/pcm) with the
small configuration of tests/maml_cli.rs.
"""

from __future__ import annotations

import json
import os
import pickle
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

import pcm

REPO = Path(__file__).resolve().parents[3]
SMALL = """
meta_batch = 3
trajectories = 4
hidden = [16, 16]
checkpoint_every = 2
reachable_only = false
cg_iters = 5
"""
TARGET = (0.0, 80.0, 740.0)


def pcm_bin() -> Path | None:
    env = os.environ.get("PCM_BIN")
    if env:
        return Path(env)
    for profile in ("release", "debug"):
        p = REPO / "target" / profile / "pcm"
        if p.exists():
            return p
    return None


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`pcm meta-train --dynamics twin --iterations 1 --out pol`, then `pcm adapt --updates 0`
    of that policy on the paper's task 1 (JSON summary in adapt.json, log in adapt.mcap)."""
    exe = pcm_bin()
    if exe is None or not exe.exists():
        pytest.skip("no pcm binary (set PCM_BIN or cargo build)")
    d = tmp_path_factory.mktemp("policy")
    (d / "small.toml").write_text(SMALL)
    subprocess.run(
        [str(exe), "meta-train", "--dynamics", "twin", "--iterations", "1", "--quiet",
         "--config", "small.toml", "--out", "pol"],
        cwd=d, check=True, capture_output=True, timeout=600,
    )
    out = subprocess.run(
        [str(exe), "adapt", "--init", "pol", "--updates", "0", "--json", "--log", "adapt.mcap",
         "--target", ",".join(str(v) for v in TARGET)],
        cwd=d, check=True, capture_output=True, text=True, timeout=600,
    )
    (d / "adapt.json").write_text(out.stdout)
    return d


@pytest.fixture()
def pol(run: Path) -> pcm.Policy:
    return pcm.Policy.load(run / "pol")


def numpy_mean(path: Path, obs: np.ndarray) -> np.ndarray:
    """Reference μ(obs) in NumPy from the safetensors file itself (header parsed by hand)."""
    buf = path.read_bytes()
    (n,) = struct.unpack("<Q", buf[:8])
    header = json.loads(buf[8 : 8 + n])
    body = buf[8 + n :]

    def tensor(name: str) -> np.ndarray:
        t = header[name]
        assert t["dtype"] == "F32"
        lo, hi = t["data_offsets"]
        return np.frombuffer(body[lo:hi], dtype="<f4").reshape(t["shape"])

    layers = sum(1 for k in header if k.endswith(".weight"))
    h = obs.astype(np.float64)
    for i in range(layers):
        h = h @ tensor(f"layers.{i}.weight").T.astype(np.float64) + tensor(f"layers.{i}.bias")
        if i + 1 < layers:
            h = np.tanh(h)
    return h


def episode(pol: pcm.Policy, env: pcm.ReachEnv, seed: int = 0) -> np.ndarray:
    obs, info = env.reset(seed=seed)
    positions = []
    truncated = False
    while not truncated:
        obs, _, _, truncated, info = env.step(pol.mean(obs))
        positions.append(info["position"])
    return np.array(positions)


def test_load_gives_the_architecture_and_metadata(run: Path, pol: pcm.Policy) -> None:
    assert (pol.obs_dim, pol.act_dim, pol.hidden) == (6, 6, [16, 16])
    assert pol.n_params == 6 * 16 + 16 + 16 * 16 + 16 + 16 * 6 + 6 + 6
    meta = pol.metadata
    assert meta["format"] == "pcm-maml-policy/1"
    assert meta["arch"] == {"obs_dim": 6, "hidden": [16, 16], "act_dim": 6}
    assert meta == json.loads((run / "pol" / "policy.json").read_text())
    # A directory or the file itself.
    same = pcm.Policy.load(run / "pol" / "policy.safetensors")
    obs = np.linspace(0, 1, 6, dtype=np.float32)
    np.testing.assert_array_equal(same.mean(obs), pol.mean(obs))
    assert pol.log_std.dtype == np.float32 and pol.log_std.shape == (6,)
    assert "hidden=[16, 16]" in repr(pol)


def test_mean_matches_the_weights_in_the_file(run: Path, pol: pcm.Policy) -> None:
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 1, size=(32, 6)).astype(np.float32)
    ref = numpy_mean(run / "pol" / "policy.safetensors", obs)
    mu = pol.mean(obs)
    assert mu.dtype == np.float32 and mu.shape == (32, 6)
    np.testing.assert_allclose(mu, ref, rtol=1e-5, atol=1e-5)
    # One observation at a time gives the same rows; float64 input the same as float32.
    for i in (0, 7, 31):
        one = pol.mean(obs[i])
        assert one.shape == (6,) and one.dtype == np.float32
        np.testing.assert_allclose(one, mu[i], rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(pol.mean(obs.astype(np.float64)), mu)
    np.testing.assert_array_equal(pol.mean(obs[:3].tolist()), mu[:3])


def test_act_is_seeded_and_deterministic_gives_the_mean(pol: pcm.Policy) -> None:
    obs = np.full((1000, 6), 0.3, dtype=np.float32)
    mu = pol.mean(obs)
    np.testing.assert_array_equal(pol.act(obs, deterministic=True), mu)
    a = pol.act(obs, seed=7)
    assert a.dtype == np.float32 and a.shape == (1000, 6)
    np.testing.assert_array_equal(a, pol.act(obs, seed=7))
    assert not np.array_equal(a, pol.act(obs, seed=8))
    assert not np.array_equal(pol.act(obs), pol.act(obs))  # the policy's own stream
    sigma = np.exp(pol.log_std.astype(np.float64))
    z = (a - mu) / sigma
    assert abs(z.mean()) < 0.1 and abs(z.std() - 1.0) < 0.1
    assert pol.act(obs[0], seed=1).shape == (6,)


def test_log_std_is_settable(pol: pcm.Policy) -> None:
    obs = np.full(6, 0.5, dtype=np.float32)
    pol.log_std = np.full(6, -30.0)  # clamped to sigma = 1e-6
    np.testing.assert_array_equal(pol.log_std, np.full(6, -30.0, dtype=np.float32))
    np.testing.assert_allclose(pol.act(obs, seed=0), pol.mean(obs), atol=1e-4)
    pol.log_std = [0.0] * 6
    np.testing.assert_array_equal(pol.log_std, np.zeros(6, dtype=np.float32))
    with pytest.raises(ValueError, match="log_std"):
        pol.log_std = np.zeros(5)
    with pytest.raises(ValueError, match="finite"):
        pol.log_std = np.full(6, np.nan)
    with pytest.raises(TypeError):
        pol.log_std = "big"


@pytest.mark.parametrize(
    "bad, exc",
    [
        (np.zeros(5, dtype=np.float32), ValueError),
        (np.zeros((2, 5), dtype=np.float32), ValueError),
        (np.zeros((2, 3, 6), dtype=np.float32), ValueError),
        (np.zeros(6, dtype=np.int64), TypeError),
        (np.full(6, np.nan, dtype=np.float32), ValueError),
        ("abcdef", TypeError),
        (None, TypeError),
        ([[1.0, 2.0], [3.0]], TypeError),
    ],
)
def test_bad_observations_raise_and_the_policy_keeps_working(
    pol: pcm.Policy, bad: object, exc: type
) -> None:
    for f in (pol.mean, pol.act, lambda o: pol.act(o, seed=1)):
        with pytest.raises(exc):
            f(bad)
    assert pol.mean(np.zeros(6, dtype=np.float32)).shape == (6,)


def test_load_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope"):
        pcm.Policy.load(tmp_path / "nope")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a policy at all")
    with pytest.raises(ValueError, match="junk.safetensors"):
        pcm.Policy.load(junk)
    with pytest.raises(TypeError):
        pcm.Policy()  # type: ignore[call-arg]


def test_save_round_trips_exactly(tmp_path: Path, pol: pcm.Policy) -> None:
    pol.log_std = np.full(6, -2.0)
    pol.save(tmp_path / "copy")
    assert (tmp_path / "copy" / "policy.json").exists()
    back = pcm.Policy.load(tmp_path / "copy")
    obs = np.random.default_rng(1).uniform(0, 1, (8, 6))
    np.testing.assert_array_equal(back.mean(obs), pol.mean(obs))
    np.testing.assert_array_equal(back.log_std, pol.log_std)
    assert back.metadata == pol.metadata
    assert not list((tmp_path / "copy").glob("*.tmp*"))
    with pytest.raises(ValueError, match="directory"):
        pol.save(tmp_path / "x.safetensors")


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_policy_pickles(pol: pcm.Policy, protocol: int) -> None:
    pol.log_std = np.full(6, -1.25)
    back = pickle.loads(pickle.dumps(pol, protocol=protocol))
    assert isinstance(back, pcm.Policy)
    obs = np.random.default_rng(2).uniform(0, 1, (16, 6)).astype(np.float32)
    np.testing.assert_array_equal(back.mean(obs), pol.mean(obs))
    np.testing.assert_array_equal(back.act(obs, seed=3), pol.act(obs, seed=3))
    np.testing.assert_array_equal(back.log_std, pol.log_std)
    assert back.metadata == pol.metadata and back.hidden == pol.hidden
    with pytest.raises(ValueError, match="pickled policy"):
        pcm._pcm._policy_from_state(b"abc", json.dumps(pol.metadata))


def test_twin_and_task_distribution_pickle() -> None:
    twin = pcm.Twin({"bending_stiffness_nm2": 6.5, "noise_mm": 0.7})
    twin.reset(seed=1)
    twin.step([300.0, 0, 0, 0, 0, 0])
    back = pickle.loads(pickle.dumps(twin))
    assert back.config == twin.config
    cmds = np.random.default_rng(3).uniform(0, 600, (10, 6))
    runs = []
    for t in (twin, back):
        t.reset(seed=5)
        runs.append(np.array([t.step(c) for c in cmds]))
    np.testing.assert_array_equal(runs[0], runs[1])

    dist = pcm.TaskDistribution(x_mm=(-100.0, 100.0), tolerance_mm=1.0,
                                twin_config={"bending_stiffness_nm2": 6.5})
    back_d = pickle.loads(pickle.dumps(dist))
    assert back_d.bounds == dist.bounds
    np.testing.assert_array_equal(back_d.sample(4, seed=2), dist.sample(4, seed=2))


def test_surrogate_pickles_as_its_files() -> None:
    s = pcm.Surrogate.untrained(hidden=8, seed=4)
    back = pickle.loads(pickle.dumps(s))
    assert back.metadata == s.metadata
    rng = np.random.default_rng(0)
    u = rng.uniform(0, 600, (5, 4, 6))
    x = rng.uniform(-100, 800, (5, 4, 3))
    np.testing.assert_array_equal(back.predict(u, x), s.predict(u, x))
    s.reset()
    back.reset()
    for c in rng.uniform(0, 600, (6, 6)):
        np.testing.assert_array_equal(back.step(c), s.step(c))


def test_user_story_meta_train_policy_on_twins_in_python(run: Path) -> None:
    """Load policy.safetensors from `pcm meta-train`, run it on the default twin (the same
    episode as `pcm adapt --updates 0` evaluates) and on a twin with other parameters."""
    pol = pcm.Policy.load(run / "pol" / "policy.safetensors")
    summary = json.loads((run / "adapt.json").read_text())
    rust = np.array(summary["final_positions"])
    assert rust.shape == (10, 3)
    # The "pressures" observation does not depend on the measured tip, so the mean actions —
    # and the commands and the true tip — are those of the Rust evaluation; only the camera
    # noise (sigma 0.5 mm there, switched off here) differs.
    env = pcm.ReachEnv(target=TARGET, twin_config={"noise_mm": 0.0})
    py = episode(pol, env)
    np.testing.assert_allclose(py, rust, atol=2.5)
    err = py[-1] - np.array(TARGET)
    np.testing.assert_allclose(err, summary["final_error_mm"], atol=2.5)

    stiff = pcm.ReachEnv(target=TARGET, twin_config={"bending_stiffness_nm2": 6.5,
                                                     "noise_mm": 0.0})
    on_stiff = episode(pol, stiff)
    assert np.isfinite(on_stiff).all()
    assert np.abs(on_stiff - py).max() > 0.1  # another plant, another trajectory
    # The same policy after a pickle round trip (as a Ray worker receives it) gives the same.
    np.testing.assert_array_equal(episode(pickle.loads(pickle.dumps(pol)), stiff), on_stiff)
