"""Plants: ``dynamics="twin:PLANT.toml"`` (a twin described by a TOML file of TwinConfig fields)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pcm

ARMS = Path(__file__).resolve().parents[3] / "arms"


def test_reach_env_on_a_shipped_arm() -> None:
    env = pcm.ReachEnv(dynamics=f"twin:{ARMS / 'stiff.toml'}", target=pcm.PAPER_TASK_1)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(np.zeros(6, dtype=np.float32))
    assert np.isfinite(obs).all()


def test_bad_plant_files_name_the_file_and_the_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad-plant.toml"
    bad.write_text("# out of range\nbending_stiffness_nm2 = -2\n")
    with pytest.raises(ValueError, match=r"bad-plant\.toml.*bending_stiffness_nm2"):
        pcm.ReachEnv(dynamics=f"twin:{bad}", target=pcm.PAPER_TASK_1)
    bad.write_text("bending_stifness = 6\n")
    with pytest.raises(ValueError, match=r"(?s)bad-plant\.toml.*bending_stifness"):
        pcm.ReachEnv(dynamics=f"twin:{bad}", target=pcm.PAPER_TASK_1)
    with pytest.raises(FileNotFoundError, match="missing.toml"):
        pcm.ReachEnv(dynamics=f"twin:{tmp_path / 'missing.toml'}", target=pcm.PAPER_TASK_1)
