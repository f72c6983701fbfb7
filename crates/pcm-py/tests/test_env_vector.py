"""pcm.VecReachEnv: Gymnasium 1.x vector API, autoreset modes against Gymnasium's own
SyncVectorEnv over pcm.ReachEnv, errors and registration."""

from __future__ import annotations

import threading

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import pcm

N = 4
TARGETS = np.array([[0, 80, 740], [22, -166, 736], [40, 80, 740], [-50, 30, 760]], float)


def _actions(steps: int, n: int = N) -> np.ndarray:
    return np.random.default_rng(7).uniform(-1.3, 1.3, (steps, n, 6)).astype(np.float32)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_autoreset_matches_gymnasium_sync_vector_env(mode: AutoresetMode) -> None:
    venv = pcm.VecReachEnv(N, targets=TARGETS, obs_mode="pressures_position", autoreset_mode=mode)
    assert venv.metadata["autoreset_mode"] == mode
    assert isinstance(venv, gym.vector.VectorEnv)
    ref = SyncVectorEnv(
        [lambda t=t: pcm.ReachEnv(target=t, obs_mode="pressures_position") for t in TARGETS],
        autoreset_mode=mode,
    )
    assert venv.single_observation_space == ref.single_observation_space
    assert venv.observation_space == ref.observation_space
    assert venv.action_space == ref.action_space
    o1, i1 = venv.reset(seed=3)
    o2, i2 = ref.reset(seed=3)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(i1["position"], i2["position"])
    ended = 0
    for a in _actions(25):
        o1, r1, te1, tr1, i1 = venv.step(a)
        o2, r2, te2, tr2, i2 = ref.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(te1, te2)
        np.testing.assert_array_equal(tr1, tr2)
        assert o1.dtype == np.float32 and r1.dtype == np.float64 and tr1.dtype == np.bool_
        for key in ("position", "target", "distance", "error", "pressures", "t"):
            np.testing.assert_array_equal(i1[key], i2[key], err_msg=key)
            np.testing.assert_array_equal(i1["_" + key], i2["_" + key], err_msg=key)
        assert ("final_obs" in i1) == ("final_obs" in i2)
        if "final_obs" in i2:
            ended += 1
            np.testing.assert_array_equal(i1["_final_obs"], i2["_final_obs"])
            for a_, b_ in zip(i1["final_obs"], i2["final_obs"], strict=True):
                assert (a_ is None) == (b_ is None)
                if a_ is not None:
                    np.testing.assert_array_equal(a_, b_)
            for key in ("position", "distance", "_position"):
                np.testing.assert_array_equal(i1["final_info"][key], i2["final_info"][key])
    assert tr1.dtype == np.bool_
    if mode == AutoresetMode.SAME_STEP:
        assert ended == 2  # steps 10 and 20


def test_next_step_autoreset_semantics() -> None:
    venv = pcm.VecReachEnv(N)
    venv.reset(seed=0)
    for t in range(1, 11):
        obs, rewards, terminated, truncated, info = venv.step(np.full((N, 6), 0.5, np.float32))
        assert truncated.all() == (t == 10) and not terminated.any()
    assert (rewards < 0).all()
    obs, rewards, terminated, truncated, info = venv.step(np.ones((N, 6), np.float32))
    np.testing.assert_array_equal(obs, np.zeros((N, 6), np.float32))  # reset, action ignored
    np.testing.assert_array_equal(rewards, np.zeros(N))
    assert not truncated.any() and not terminated.any()
    np.testing.assert_array_equal(info["t"], np.zeros(N))


def test_disabled_autoreset_needs_a_masked_reset() -> None:
    venv = pcm.VecReachEnv(N, autoreset_mode="Disabled")
    assert venv.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    venv.reset(seed=0)
    for _ in range(10):
        venv.step(np.zeros((N, 6), np.float32))
    with pytest.raises(RuntimeError, match="episode is over"):
        venv.step(np.zeros((N, 6), np.float32))
    mask = np.array([True, False, True, True])
    with pytest.raises(RuntimeError, match="arm 1"):
        venv.reset(options={"reset_mask": mask})
        venv.step(np.zeros((N, 6), np.float32))
    obs, info = venv.reset(options={"reset_mask": np.array([False, True, False, False])})
    np.testing.assert_array_equal(info["_t"], [False, True, False, False])
    obs, *_, info = venv.step(np.zeros((N, 6), np.float32))
    np.testing.assert_array_equal(info["t"], np.ones(N))
    with pytest.raises(TypeError):
        venv.reset(options={"reset_mask": [True] * N})
    with pytest.raises(ValueError):
        venv.reset(options={"reset_mask": np.zeros(N, bool)})


def test_vector_env_equals_single_envs_and_seeds_reproduce() -> None:
    venv = pcm.VecReachEnv(N, targets=TARGETS, obs_mode="goal")
    singles = [pcm.ReachEnv(target=t, obs_mode="goal") for t in TARGETS]
    acts = _actions(10)
    obs, _ = venv.reset(seed=11)
    for i, e in enumerate(singles):
        np.testing.assert_array_equal(obs[i], e.reset(seed=11 + i)[0])
    run1 = []
    for a in acts:
        obs, r, *_ = venv.step(a)
        run1.append((obs, r))
        for i, e in enumerate(singles):
            o, ri, *_ = e.step(a[i])
            np.testing.assert_array_equal(obs[i], o)
            assert r[i] == ri
    venv.reset(seed=11)
    for (o_ref, r_ref), a in zip(run1, acts, strict=True):
        obs, r, *_ = venv.step(a)
        np.testing.assert_array_equal(obs, o_ref)
        np.testing.assert_array_equal(r, r_ref)
    venv.reset(seed=[11, 12, 13, 14])
    np.testing.assert_array_equal(venv.step(acts[0])[1], run1[0][1])


def test_wrong_actions_raise_and_the_env_keeps_working() -> None:
    venv = pcm.VecReachEnv(N)
    venv.reset(seed=0)
    for bad, exc in [
        (np.zeros((N, 5), np.float32), ValueError),
        (np.zeros(6, np.float32), ValueError),
        (np.zeros((N + 1, 6)), ValueError),
        (np.zeros((N, 6), np.int32), TypeError),
        ("x", TypeError),
    ]:
        with pytest.raises(exc):
            venv.step(bad)
    a = np.zeros((N, 6), np.float32)
    a[2, 3] = np.nan
    with pytest.raises(ValueError, match=r"non-finite action \(arm 2\)"):
        venv.step(a)
    *_, info = venv.step(np.zeros((N, 6), np.float64))
    np.testing.assert_array_equal(info["t"], np.ones(N))
    with pytest.raises(ValueError):
        pcm.VecReachEnv(N, targets=np.zeros((N - 1, 3)))
    with pytest.raises(ValueError):
        pcm.VecReachEnv(0)
    with pytest.raises(ValueError):
        pcm.VecReachEnv(N, autoreset_mode="Sometimes")


def test_targets_per_arm_and_task_seed() -> None:
    venv = pcm.VecReachEnv(3, task_seed=9)
    t = venv.targets
    assert t.shape == (3, 3) and len({tuple(r) for r in t}) == 3
    dist, twin = pcm.TaskDistribution(), pcm.Twin()
    assert all(dist.contains(r) and twin.is_reachable(r) for r in t)
    np.testing.assert_array_equal(pcm.VecReachEnv(3, task_seed=9).targets, t)
    venv.targets = (0.0, 80.0, 740.0)
    np.testing.assert_array_equal(venv.targets, np.tile(pcm.PAPER_TASK_1, (3, 1)))
    _, info = venv.reset(seed=0, options={"targets": TARGETS[:3]})
    np.testing.assert_array_equal(info["target"], TARGETS[:3])


def test_make_vec_uses_the_native_vector_env() -> None:
    envs = gym.make_vec("pcm/Reach-v0", num_envs=3, vectorization_mode="vector_entry_point",
                        target=(0.0, 80.0, 740.0))
    assert isinstance(envs.unwrapped, pcm.VecReachEnv)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (3, 6)
    envs.step(envs.action_space.sample())
    envs.close()


def test_steps_from_several_threads_do_not_crash() -> None:
    envs = [pcm.VecReachEnv(128) for _ in range(2)]
    errors: list[BaseException] = []

    def run(v: pcm.VecReachEnv) -> None:
        try:
            v.reset(seed=0)
            for _ in range(30):
                v.step(np.zeros((128, 6), np.float32))
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=run, args=(v,)) for v in envs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    o0 = envs[0].step(np.zeros((128, 6), np.float32))[0]
    o1 = envs[1].step(np.zeros((128, 6), np.float32))[0]
    np.testing.assert_array_equal(o0, o1)
