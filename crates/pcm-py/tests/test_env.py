"""pcm.ReachEnv: the Gymnasium API, checkers, errors, seeding and the SPEC §6 semantics."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pcm

OBS_MODES = {"pressures": 6, "pressures_position": 9, "goal": 12}


@pytest.mark.parametrize("obs_mode", sorted(OBS_MODES))
def test_gymnasium_check_env_passes_without_warnings(obs_mode: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = pcm.ReachEnv(obs_mode=obs_mode)
        check_env(env)
        assert env.observation_space.shape == (OBS_MODES[obs_mode],)
        assert env.observation_space.dtype == np.float32
        assert env.action_space == gym.spaces.Box(-1.0, 1.0, (6,), np.float32)


def test_gymnasium_make_env_passes_the_checkers_without_warnings() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("pcm/Reach-v0", obs_mode="goal", task_seed=3)
        assert env.spec is not None and env.spec.id == "pcm/Reach-v0"
        assert isinstance(env.unwrapped, pcm.ReachEnv)
        check_env(env.unwrapped)
        # The wrapped env as users get it, through make's own PassiveEnvChecker.
        obs, info = env.reset(seed=0)
        assert obs in env.observation_space
        for t in range(1, 11):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert obs in env.observation_space
            assert truncated == (t == 10)
        env.close()


def test_stable_baselines3_check_env() -> None:
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for obs_mode in OBS_MODES:
            sb3_env_checker.check_env(pcm.ReachEnv(obs_mode=obs_mode), warn=True)


def test_step_returns_python_types_and_fresh_float32_arrays() -> None:
    env = pcm.ReachEnv(obs_mode="pressures_position")
    obs0, info0 = env.reset(seed=1)
    obs, reward, terminated, truncated, info = env.step(np.zeros(6, np.float32))
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert obs.dtype == np.float32 and obs.shape == (9,)
    assert obs is not obs0 and not np.shares_memory(obs, obs0)
    assert info["position"] is not info0["position"]
    assert set(info) == {"position", "target", "distance", "error", "pressures", "t"}
    np.testing.assert_allclose(info["error"], info["position"] - info["target"])
    assert info["distance"] == pytest.approx(float(np.linalg.norm(info["error"])))
    assert reward == pytest.approx(-info["distance"] ** 2 / 100.0**2)
    assert info["t"] == 1 and info0["t"] == 0
    obs[:] = 5.0  # mutating a returned array changes nothing inside
    assert env.step(np.zeros(6))[0][0] == 0.0


def test_actions_are_clipped_and_pressures_clamped() -> None:
    env = pcm.ReachEnv()
    env.reset(seed=0)
    obs, *_, info = env.step(np.array([0.37, 5.0, -3.0, 1.0, -0.25, 0.0], np.float32))
    np.testing.assert_allclose(info["pressures"], [37.0, 100.0, 0.0, 100.0, 0.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(obs, info["pressures"] / 600.0, rtol=1e-6)
    for _ in range(8):
        obs, *_, info = env.step([1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    np.testing.assert_array_equal(info["pressures"], np.full(6, 600.0))
    np.testing.assert_array_equal(obs, np.ones(6, np.float32))
    env2 = pcm.ReachEnv(delta_u_max_kpa=25.0)
    env2.reset(seed=0, options={"initial_pressures": [590, 10, 0, 0, 0, 0]})
    *_, info = env2.step([1.0, -1.0, 0.5, 0, 0, 0])
    np.testing.assert_allclose(info["pressures"], [600.0, 0.0, 12.5, 0, 0, 0])


def test_episode_truncates_at_horizon_and_then_requires_reset() -> None:
    env = pcm.ReachEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(6))
    env.reset(seed=0)
    flags = [env.step(np.zeros(6))[2:4] for _ in range(10)]
    assert flags == [(False, False)] * 9 + [(False, True)]
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(np.zeros(6))
    env.reset()
    env.step(np.zeros(6))
    short = pcm.ReachEnv(horizon=3)
    short.reset(seed=0)
    assert [short.step(np.zeros(6))[3] for _ in range(3)] == [False, False, True]


@pytest.mark.parametrize(
    "bad, exc",
    [
        (np.zeros(5, np.float32), ValueError),
        (np.zeros((1, 6), np.float32), ValueError),
        (np.zeros(7), ValueError),
        ([0.0] * 5, ValueError),
        (np.zeros(6, np.int64), TypeError),
        (np.zeros(6, np.complex64), TypeError),
        (np.array(["a"] * 6), TypeError),
        ("abcdef", TypeError),
        (None, TypeError),
        (0.5, TypeError),
        ({"a": 1}, TypeError),
    ],
)
def test_wrong_shape_or_dtype_raises_and_env_keeps_working(bad: object, exc: type) -> None:
    env = pcm.ReachEnv()
    env.reset(seed=0)
    env.step(np.full(6, 0.1, np.float32))
    with pytest.raises(exc):
        env.step(bad)
    obs, reward, terminated, truncated, info = env.step(np.full(6, 0.1, np.float32))
    assert info["t"] == 2
    np.testing.assert_allclose(info["pressures"], np.full(6, 20.0), atol=1e-4)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_action_is_rejected_with_a_clear_message(value: float) -> None:
    env = pcm.ReachEnv()
    env.reset(seed=0)
    action = np.zeros(6, np.float32)
    action[2] = value
    with pytest.raises(ValueError, match="non-finite action"):
        env.step(action)
    *_, info = env.step(np.zeros(6, np.float32))
    assert info["t"] == 1  # the rejected step did not count


def _trajectory(env: gym.Env, seed: int | None, actions: np.ndarray) -> list:
    obs, info = env.reset(seed=seed)
    out = [(obs.copy(), 0.0, info["position"].copy())]
    for a in actions:
        obs, r, _, _, info = env.step(a)
        out.append((obs.copy(), r, info["position"].copy()))
    return out


def _same(a: list, b: list) -> bool:
    return all(
        np.array_equal(x[0], y[0]) and x[1] == y[1] and np.array_equal(x[2], y[2])
        for x, y in zip(a, b, strict=True)
    )


def test_reset_with_a_seed_reproduces_trajectories() -> None:
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (10, 6)).astype(np.float32)
    env = pcm.ReachEnv(obs_mode="pressures_position")
    a = _trajectory(env, 42, actions)
    b = _trajectory(env, 42, actions)
    c = _trajectory(env, 43, actions)
    assert _same(a, b)
    assert not _same(a, c)  # the seed drives the sensor noise
    # Unseeded resets after a seeded one are reproducible too, and a new env agrees.
    a2 = _trajectory(env, None, actions)
    env2 = pcm.ReachEnv(obs_mode="pressures_position")
    assert _same(_trajectory(env2, 43, actions), c)
    assert _same(_trajectory(env2, None, actions), a2)
    assert not _same(a2, c)
    # Noise-free twin: the seed no longer matters.
    quiet = pcm.ReachEnv(obs_mode="pressures_position", twin_config={"noise_mm": 0.0})
    assert _same(_trajectory(quiet, 1, actions), _trajectory(quiet, 2, actions))


def test_episode_starts_at_rest_and_reset_options_apply() -> None:
    env = pcm.ReachEnv(obs_mode="goal", twin_config={"noise_mm": 0.0})
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs[:6], np.zeros(6, np.float32))
    np.testing.assert_allclose(info["position"], [0.0, 0.0, 830.0], atol=0.1)
    np.testing.assert_allclose(obs[9:], np.array([0, 80, 10]) / 200.0, rtol=1e-6)
    obs, info = env.reset(options={"target": [22.0, -166.0, 736.0], "initial_pressures": np.full(6, 300.0)})
    np.testing.assert_array_equal(info["target"], pcm.PAPER_TASK_2)
    np.testing.assert_allclose(obs[:6], np.full(6, 0.5))
    np.testing.assert_array_equal(env.target, [22.0, -166.0, 736.0])
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"targte": [0, 0, 700]})
    with pytest.raises(ValueError, match="initial pressures"):
        env.reset(options={"initial_pressures": [700, 0, 0, 0, 0, 0]})
    with pytest.raises(ValueError):
        env.reset(options={"target": [0, np.nan, 700]})
    env.reset(seed=0)


def test_constructor_arguments_are_validated() -> None:
    with pytest.raises(ValueError, match="obs_mode"):
        pcm.ReachEnv(obs_mode="pixels")
    with pytest.raises(ValueError, match="horizon"):
        pcm.ReachEnv(horizon=0)
    with pytest.raises(ValueError, match="delta_u_max_kpa"):
        pcm.ReachEnv(delta_u_max_kpa=-5.0)
    with pytest.raises(ValueError, match="either target or task_seed"):
        pcm.ReachEnv(target=(0, 0, 700), task_seed=1)
    with pytest.raises(ValueError, match="target"):
        pcm.ReachEnv(target=(0, 0))
    with pytest.raises(ValueError, match="unknown field"):
        pcm.ReachEnv(twin_config={"nosie_mm": 1.0})
    with pytest.raises(ValueError, match="noise_mm"):
        pcm.ReachEnv(twin_config={"noise_mm": -1.0})
    with pytest.raises(TypeError):
        pcm.ReachEnv(twin_config="noise_mm=0")
    with pytest.raises(FileNotFoundError, match="dynamics"):
        pcm.ReachEnv(dynamics="/nonexistent/model/dir")
    with pytest.raises(TypeError):
        pcm.ReachEnv(dynamics=3)
    with pytest.raises(ValueError, match="render"):
        pcm.ReachEnv(render_mode="human")
    with pytest.raises((ValueError, TypeError)):
        pcm.ReachEnv().reset(seed=-1)


def test_task_seed_draws_a_reachable_target() -> None:
    a = pcm.ReachEnv(task_seed=5).target
    assert np.array_equal(a, pcm.ReachEnv(task_seed=5).target)
    assert not np.array_equal(a, pcm.ReachEnv(task_seed=6).target)
    assert pcm.TaskDistribution().contains(a)
    assert pcm.Twin().is_reachable(a)
    np.testing.assert_array_equal(pcm.ReachEnv().target, pcm.PAPER_TASK_1)


def test_resampled_tasks_follow_the_episode_seed() -> None:
    env = pcm.ReachEnv(obs_mode="goal", resample_task=True)
    t1 = env.reset(seed=1)[1]["target"]
    t2 = env.reset(seed=2)[1]["target"]
    assert not np.array_equal(t1, t2)
    np.testing.assert_array_equal(env.reset(seed=1)[1]["target"], t1)
    assert pcm.Twin().is_reachable(t2)


def test_spec_recreates_a_directly_built_env() -> None:
    env = pcm.ReachEnv(obs_mode="goal", target=(10.0, 20.0, 700.0), horizon=5)
    again = env.spec.make()
    assert again.unwrapped.horizon == 5
    np.testing.assert_array_equal(again.unwrapped.target, [10.0, 20.0, 700.0])
    assert again.observation_space == env.observation_space


def test_reward_option_distance_and_bad_name() -> None:
    target = (0.0, 80.0, 740.0)
    action = np.full(6, 0.3, dtype=np.float32)
    rewards = {}
    for kind in ("squared", "distance"):
        env = pcm.ReachEnv(target=target, reward=kind)
        env.reset(seed=3)
        _, r, _, _, info = env.step(action)
        rewards[kind] = (r, info["distance"])
    r_sq, d = rewards["squared"]
    r_d, d2 = rewards["distance"]
    assert d == pytest.approx(d2)
    assert r_sq == pytest.approx(-(d**2) / 100.0**2)
    assert r_d == pytest.approx(-d / 100.0)
    venv = pcm.VecReachEnv(2, targets=target, reward="distance")
    venv.reset(seed=3)
    _, rv, _, _, _ = venv.step(np.stack([action, action]))
    assert rv[0] == pytest.approx(r_d)
    with pytest.raises(ValueError, match="reward"):
        pcm.ReachEnv(reward="cubic")


UNREACHABLE = (0.0, 0.0, 900.0)  # above the rest pose (0, 0, 830): the tip is highest at rest


def _nearest(message: str) -> tuple[np.ndarray, float]:
    """The nearest reachable point and its distance, as the refusal names them."""
    tail = message.split("nearest reachable point is (")[1]
    xyz, rest = tail.split(") mm, ", 1)
    return np.array([float(v) for v in xyz.split(", ")]), float(rest.split(" mm away")[0])


def test_an_unreachable_target_is_refused_with_the_nearest_reachable_point() -> None:
    with pytest.raises(ValueError, match="not statically reachable") as err:
        pcm.ReachEnv(target=UNREACHABLE)
    message = str(err.value)
    assert "allow_unreachable=True" in message
    nearest, distance = _nearest(message)
    assert nearest[2] <= 830.1
    assert abs(np.linalg.norm(nearest - np.array(UNREACHABLE)) - distance) < 0.2
    # The nearest point it names is itself accepted.
    pcm.ReachEnv(target=tuple(nearest))

    env = pcm.ReachEnv()  # the paper's task 1, reachable
    with pytest.raises(ValueError, match="not statically reachable"):
        env.reset(seed=0, options={"target": UNREACHABLE})
    with pytest.raises(ValueError, match="not statically reachable"):
        env.target = UNREACHABLE
    np.testing.assert_array_equal(env.target, [0.0, 80.0, 740.0])

    with pytest.raises(ValueError, match=r"targets\[1\].*not statically reachable"):
        pcm.VecReachEnv(2, targets=[(0.0, 80.0, 740.0), UNREACHABLE])
    venv = pcm.VecReachEnv(2)
    with pytest.raises(ValueError, match="not statically reachable"):
        venv.reset(seed=0, options={"targets": UNREACHABLE})


def test_allow_unreachable_runs_an_unreachable_target() -> None:
    env = pcm.ReachEnv(target=UNREACHABLE, allow_unreachable=True)
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["target"], UNREACHABLE)
    _, _, _, _, info = env.step(np.zeros(6, dtype=np.float32))
    assert info["distance"] > 60.0
    env = gym.make("pcm/Reach-v0", target=UNREACHABLE, allow_unreachable=True)
    env.reset(seed=0)
    venv = pcm.VecReachEnv(2, targets=UNREACHABLE, allow_unreachable=True)
    venv.reset(seed=0)
    np.testing.assert_array_equal(venv.targets, [UNREACHABLE, UNREACHABLE])
