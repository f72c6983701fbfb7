"""Type stubs of the native module `pcm._pcm` (Rust, pyo3)."""

from collections.abc import Callable
from typing import Any

import os

import numpy as np
import numpy.typing as npt

__version__: str
PAPER_TASK_1: tuple[float, float, float]
PAPER_TASK_2: tuple[float, float, float]
HARDWARE_TASK: tuple[float, float, float]

_Floats = npt.ArrayLike

class ReachCore:
    """Native core of `pcm.ReachEnv`."""

    def __init__(
        self,
        dynamics: str = "twin",
        target: _Floats | None = None,
        task_seed: int | None = None,
        obs_mode: str = "pressures",
        horizon: int = 10,
        delta_u_max_kpa: float = 100.0,
        reward_scale_mm: float = 100.0,
        twin_config: dict[str, Any] | None = None,
        resample_task: bool = False,
        reward: str = "squared",
        allow_unreachable: bool = False,
    ) -> None: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def obs_low(self) -> list[float]: ...
    @property
    def obs_high(self) -> list[float]: ...
    @property
    def horizon(self) -> int: ...
    @property
    def p_max(self) -> float: ...
    @property
    def dt(self) -> float: ...
    @property
    def t(self) -> int: ...
    @property
    def episode_seed(self) -> int: ...
    @property
    def target(self) -> npt.NDArray[np.float64]: ...
    @target.setter
    def target(self, value: _Floats) -> None: ...
    def reset(
        self,
        seed: int | None = None,
        initial_pressures: _Floats | None = None,
        target: _Floats | None = None,
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]: ...
    def step(
        self, action: _Floats
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]: ...

class VecCore:
    """Native core of `pcm.VecReachEnv`."""

    def __init__(
        self,
        num_envs: int,
        dynamics: str = "twin",
        targets: _Floats | None = None,
        task_seed: int | None = None,
        obs_mode: str = "pressures",
        horizon: int = 10,
        delta_u_max_kpa: float = 100.0,
        reward_scale_mm: float = 100.0,
        twin_config: dict[str, Any] | None = None,
        autoreset_mode: str = "NextStep",
        reward: str = "squared",
        allow_unreachable: bool = False,
    ) -> None: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def obs_low(self) -> list[float]: ...
    @property
    def obs_high(self) -> list[float]: ...
    @property
    def horizon(self) -> int: ...
    @property
    def autoreset_mode(self) -> str: ...
    @property
    def targets(self) -> npt.NDArray[np.float64]: ...
    @targets.setter
    def targets(self, value: _Floats) -> None: ...
    def reset(
        self, seeds: list[int | None], mask: list[bool] | None = None
    ) -> tuple[npt.NDArray[np.float32], dict[str, npt.NDArray[Any]]]: ...
    def step(
        self, actions: _Floats
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float64],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        dict[str, npt.NDArray[Any]],
        npt.NDArray[np.bool_],
        npt.NDArray[np.float32] | None,
        dict[str, npt.NDArray[Any]] | None,
    ]: ...

class Twin:
    """The physics twin of the two-section arm; positions in mm, pressures in kPa."""

    def __init__(self, config: dict[str, Any] | None = None) -> None: ...
    @property
    def config(self) -> dict[str, Any]: ...
    @property
    def dt(self) -> float: ...
    @property
    def p_max(self) -> float: ...
    def reset(self, pressures: _Floats | None = None, seed: int = 0) -> npt.NDArray[np.float64]: ...
    def step(self, command: _Floats) -> npt.NDArray[np.float64]: ...
    def static_tip(self, pressures: _Floats) -> npt.NDArray[np.float64]: ...
    def true_tip(self) -> npt.NDArray[np.float64]: ...
    def pressures(self) -> npt.NDArray[np.float64]: ...
    def inverse_kinematics(
        self,
        target: _Floats,
        restarts: int = 8,
        max_iterations: int = 60,
        tolerance_mm: float = 0.01,
        seed: int = 0,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]: ...
    def is_reachable(self, target: _Floats, tol_mm: float = 0.5) -> bool: ...
    def __reduce__(self) -> tuple[type[Twin], tuple[dict[str, Any]]]: ...

class TaskDistribution:
    """Targets uniform over a box, statically reachable ones only."""

    def __init__(
        self,
        x_mm: tuple[float, float] = (-200.0, 200.0),
        y_mm: tuple[float, float] = (-200.0, 200.0),
        z_mm: tuple[float, float] = (630.0, 830.0),
        tolerance_mm: float = 0.5,
        twin_config: dict[str, Any] | None = None,
    ) -> None: ...
    @property
    def bounds(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]: ...
    def sample(self, n: int, seed: int = 0) -> npt.NDArray[np.float64]: ...
    def contains(self, target: _Floats) -> bool: ...
    def is_reachable(self, target: _Floats) -> bool: ...
    def __reduce__(self) -> tuple[type[TaskDistribution], tuple[Any, ...]]: ...

class Surrogate:
    """The LSTM surrogate of the arm (SPEC section 5); positions in mm, pressures in kPa."""

    @staticmethod
    def load(dir: str | os.PathLike[str]) -> Surrogate: ...
    @staticmethod
    def untrained(hidden: int = 200, variant: str = "pressures", seed: int = 0) -> Surrogate: ...
    @staticmethod
    def train(
        dataset: Any,
        *,
        config: dict[str, Any] | Any | None = None,
        progress: Callable[[dict[str, Any]], Any] | None = None,
        **fields: Any,
    ) -> Surrogate:
        """Train on a `pcm.Dataset` (or a CSV/MCAP path) as `pcm train-dynamics` does; see
        `pcm.pipeline.train_surrogate`."""
        ...
    def save(self, dir: str | os.PathLike[str]) -> None: ...
    @property
    def metadata(self) -> dict[str, Any]: ...
    @property
    def dt(self) -> float: ...
    @property
    def p_max(self) -> float: ...
    def reset(self, pressures: _Floats | None = None) -> npt.NDArray[np.float64]: ...
    def step(self, command: _Floats) -> npt.NDArray[np.float64]: ...
    def predict(self, pressures: _Floats, positions: _Floats) -> npt.NDArray[np.float64]: ...
    def __reduce__(self) -> tuple[Any, tuple[bytes, bytes]]: ...

def _surrogate_from_files(weights: bytes, metadata: bytes) -> Surrogate: ...

class Policy:
    """A Gaussian MLP policy written by `pcm meta-train` or `pcm adapt --save`."""

    @staticmethod
    def load(path: str | os.PathLike[str]) -> Policy: ...
    def save(self, dir: str | os.PathLike[str]) -> None: ...
    def mean(self, obs: _Floats) -> npt.NDArray[np.float32]: ...
    def act(
        self, obs: _Floats, seed: int | None = None, deterministic: bool = False
    ) -> npt.NDArray[np.float32]: ...
    @property
    def log_std(self) -> npt.NDArray[np.float32]: ...
    @log_std.setter
    def log_std(self, value: _Floats) -> None: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def act_dim(self) -> int: ...
    @property
    def hidden(self) -> list[int]: ...
    @property
    def n_params(self) -> int: ...
    @property
    def metadata(self) -> dict[str, Any]: ...
    def __reduce__(self) -> tuple[Any, tuple[bytes, str]]: ...

def _policy_from_state(params: bytes, metadata: str) -> Policy: ...

def read_log(
    path: str | os.PathLike[str],
) -> tuple[dict[str, dict[str, npt.NDArray[Any]]], dict[str, Any] | None]: ...

# ---- the pipeline's native halves (wrapped by pcm.pipeline and pcm.config) ----------------------

_F64 = npt.NDArray[np.float64]

def _babble(
    dynamics: Any | None,
    config_json: str | None,
    progress: Callable[[int, int], Any] | None = None,
) -> tuple[_F64, _F64, _F64, str]: ...
def _read_dataset(path: str | os.PathLike[str]) -> tuple[_F64, _F64, _F64, str]: ...
def _write_csv(t: _F64, u: _F64, x: _F64, path: str | os.PathLike[str]) -> None: ...
def _train_surrogate(
    t: _F64,
    u: _F64,
    x: _F64,
    config_json: str | None,
    progress: Callable[[dict[str, Any]], Any] | None = None,
) -> Surrogate: ...
def _meta_train(
    dynamics: Any,
    twin_config_json: str | None,
    out: str | os.PathLike[str],
    config_json: str | None,
    resume: bool,
    iterations: int | None,
    progress: Callable[[dict[str, Any]], Any] | None = None,
) -> tuple[Policy, str, str]: ...
def _adapt(
    policy: Policy | str,
    dynamics: Any,
    twin_config_json: str | None,
    target: _Floats,
    config_json: str | None,
    alpha_from_policy: bool,
    allow_unreachable: bool,
    progress: Callable[[dict[str, Any]], Any] | None = None,
) -> tuple[Policy, str, str]: ...
def _evaluate(
    policy: Policy,
    dynamics: Any,
    twin_config_json: str | None,
    target: _Floats,
    seed: int,
    allow_unreachable: bool,
) -> str: ...
def _config_check(kind: str, json: str | None = None) -> str: ...
def _config_from_toml(kind: str, text: str) -> str: ...
def _config_to_toml(kind: str, json: str) -> str: ...
