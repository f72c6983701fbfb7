"""pcm.baselines: PPO and A2C (stable-baselines3) on a tiny budget.

Skipped when stable-baselines3 is not installed (CI need not install PyTorch). The budget is far
too small to learn the task; the asserts check that training ran for the budget it was given,
that the paper's settings reached stable-baselines3, and that the returned metrics are those of a
real deterministic episode of the trained policy.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import pcm

sb3 = pytest.importorskip("stable_baselines3")

from pcm import baselines  # noqa: E402

TASK_1 = (0.0, 80.0, 740.0)


@pytest.mark.parametrize("algo", ["ppo", "a2c"])
def test_tiny_budget_trains_and_reports_an_episode(algo: str) -> None:
    kwargs = {"n_steps": 64, "batch_size": 32, "n_epochs": 2} if algo == "ppo" else {"n_steps": 8}
    r = baselines.train(algo, target=TASK_1, total_timesteps=256, seed=3, eval_every=128, algo_kwargs=kwargs)
    assert r.method == algo and r.dynamics == "twin"
    assert r.target_mm == list(TASK_1)
    # SB3 trains whole rollouts: at least the budget, less than one rollout more.
    assert 256 <= r.interaction_steps < 256 + kwargs["n_steps"]
    assert r.episodes == r.interaction_steps // 10
    assert np.isfinite(r.wall_s) and r.wall_s > 0
    # The final episode: H = 10 positions, and the error is the last one minus the target.
    pos = np.asarray(r.positions_mm)
    assert pos.shape == (10, 3) and np.all(np.isfinite(pos))
    np.testing.assert_allclose(r.final_error_mm, pos[-1] - np.asarray(TASK_1), atol=1e-9)
    e = np.asarray(r.final_error_mm)
    assert r.max_abs_error_mm == pytest.approx(np.max(np.abs(e)))
    assert r.euclidean_error_mm == pytest.approx(np.linalg.norm(e))
    assert r.max_abs_error_mm <= r.euclidean_error_mm <= np.sqrt(3) * r.max_abs_error_mm + 1e-12
    # Curve: before training, at the eval points, and at the end; steps and wall time increase.
    steps = [c.interaction_steps for c in r.curve]
    assert steps[0] == 0 and steps[-1] == r.interaction_steps
    assert 128 in steps or any(s >= 128 for s in steps[1:-1])
    assert all(a < b for a, b in zip(steps, steps[1:]))
    walls = [c.wall_s for c in r.curve]
    assert all(a <= b for a, b in zip(walls, walls[1:]))
    assert r.curve[-1].max_abs_error_mm == pytest.approx(r.max_abs_error_mm)
    # The paper's settings reached SB3.
    m = r.model
    assert m.learning_rate == pytest.approx(baselines.PAPER_ACTOR_LR)
    groups = m.policy.optimizer.param_groups
    assert [g["lr"] for g in groups] == pytest.approx([1e-4, 5e-3], rel=1e-6)
    assert m.policy.net_arch == {"pi": [256], "vf": [256]}
    if algo == "ppo":
        assert m.clip_range(1.0) == pytest.approx(0.2)
    # The result serialises to JSON without the model.
    d = json.loads(json.dumps(r.to_dict()))
    assert "model" not in d and d["interaction_steps"] == r.interaction_steps


def test_evaluate_is_deterministic_and_matches_the_env() -> None:
    r = baselines.train("a2c", target=TASK_1, total_timesteps=40, seed=1, eval_every=0, algo_kwargs={"n_steps": 5})
    env = pcm.ReachEnv(target=TASK_1)
    e1, p1 = baselines.evaluate(r.model, env, seed=12345)
    e2, p2 = baselines.evaluate(r.model, env, seed=12345)
    np.testing.assert_array_equal(e1, e2)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_allclose(e1, r.final_error_mm)


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="algo"):
        baselines.train("dqn", total_timesteps=10)
    with pytest.raises(ValueError, match="total_timesteps"):
        baselines.train("ppo", total_timesteps=0)
    with pytest.raises(TypeError):
        baselines.train("ppo", total_timesteps=1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        baselines.train("ppo", target=(0.0, 0.0, 2000.0), total_timesteps=10)
