"""pcm.Twin and pcm.TaskDistribution used directly."""

from __future__ import annotations

import numpy as np
import pytest

import pcm


def test_twin_rest_pose_forward_and_inverse_kinematics() -> None:
    twin = pcm.Twin()
    assert twin.dt == pytest.approx(0.1) and twin.p_max == pytest.approx(600.0)
    np.testing.assert_allclose(twin.static_tip(np.zeros(6)), [0.0, 0.0, 830.0], atol=0.1)
    for target in (pcm.PAPER_TASK_1, pcm.PAPER_TASK_2, pcm.HARDWARE_TASK):
        pressures, tip, err = twin.inverse_kinematics(target)
        assert err <= 0.5
        assert pressures.shape == (6,) and ((pressures >= 0) & (pressures <= 600)).all()
        np.testing.assert_allclose(twin.static_tip(pressures), tip)
        assert np.linalg.norm(tip - np.asarray(target)) <= 0.5
        assert twin.is_reachable(target)
    assert not twin.is_reachable((0.0, 0.0, 950.0))


def test_twin_steps_towards_its_static_tip() -> None:
    twin = pcm.Twin({"noise_mm": 0.0, "hysteresis_kpa": 0.0})  # static_tip has no hysteresis
    assert twin.config["noise_mm"] == 0.0 and twin.config["p_max_kpa"] == 600.0
    x0 = twin.reset()
    np.testing.assert_allclose(x0, [0, 0, 830], atol=0.1)
    p = np.array([300.0, 0, 0, 300.0, 0, 0])
    for _ in range(60):
        x = twin.step(p)
    np.testing.assert_allclose(x, twin.static_tip(p), atol=1.0)
    np.testing.assert_allclose(twin.true_tip(), x)
    np.testing.assert_allclose(twin.pressures(), p, atol=1.0)
    with pytest.raises(ValueError, match="non-finite"):
        twin.step([np.nan, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError):
        twin.step([0.0] * 5)
    with pytest.raises(ValueError, match="unknown field"):
        pcm.Twin({"stiffness": 1.0})
    with pytest.raises(TypeError):
        pcm.Twin([1, 2])


def test_task_distribution_samples_reachable_targets_deterministically() -> None:
    dist = pcm.TaskDistribution()
    assert dist.bounds == ((-200.0, 200.0), (-200.0, 200.0), (630.0, 830.0))
    a = dist.sample(5, seed=1)
    assert a.shape == (5, 3) and a.dtype == np.float64
    np.testing.assert_array_equal(a, dist.sample(5, seed=1))
    assert not np.array_equal(a, dist.sample(5, seed=2))
    twin = pcm.Twin()
    for t in a:
        assert dist.contains(t) and dist.is_reachable(t) and twin.is_reachable(t)
    assert dist.sample(0).shape == (0, 3)
    with pytest.raises(ValueError, match="z_mm"):
        pcm.TaskDistribution(z_mm=(830.0, 630.0))
    with pytest.raises(RuntimeError, match="no reachable target"):
        pcm.TaskDistribution(z_mm=(1000.0, 1100.0)).sample(1)
