"""The Gymnasium environments: `ReachEnv` (one arm) and `VecReachEnv` (B arms, one native step).

The native cores (`pcm._pcm.ReachCore`, `pcm._pcm.VecCore`) do the whole step — action checks,
pressure update, dynamics, reward, observation and info — so the Python layer stays thin.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from pcm import _pcm

ENV_ID = "pcm/Reach-v0"
"""The Gymnasium id under which `ReachEnv` is registered on `import pcm`."""

_RESET_OPTIONS = frozenset({"target", "initial_pressures"})
_SEED_HIGH = 2**63 - 1


def _dynamics_arg(dynamics: str | os.PathLike[str]) -> str:
    if isinstance(dynamics, os.PathLike):
        return os.fspath(dynamics)
    if not isinstance(dynamics, str):
        raise TypeError(
            f"dynamics must be 'twin', 'twin:PLANT.toml' or a model directory, got {type(dynamics).__name__}"
        )
    return dynamics


def _spaces(core: Any) -> tuple[spaces.Box, spaces.Box]:
    """Observation and action space of one arm: the core's observation bounds, and Δu in [-1, 1]⁶."""
    obs = spaces.Box(
        low=np.asarray(core.obs_low, dtype=np.float32),
        high=np.asarray(core.obs_high, dtype=np.float32),
        dtype=np.float32,
    )
    return obs, spaces.Box(low=-1.0, high=1.0, shape=(6,), dtype=np.float32)


def _seed_arg(seed: Any, what: str = "seed") -> int | None:
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"{what} must be a non-negative int or None, got {type(seed).__name__}")
    if seed < 0:
        raise ValueError(f"{what} must be a non-negative int, got {seed}")
    return int(seed)


class ReachEnv(gym.Env[np.ndarray, np.ndarray]):
    """Reach a target position with the tip of a two-section pneumatic arm (SPEC §6).

    Observation (float32): the six commanded pressures ``u / p_max`` in [0, 1] (``obs_mode =
    "pressures"``, the paper's state); ``"pressures_position"`` appends the measured tip
    ``(x - (0, 0, 730 mm)) / 200 mm`` clipped to [-2, 2]; ``"goal"`` appends the target the same way.

    Action (float32, [-1, 1]^6): pressure increments; ``u <- clip(u + delta_u_max * clip(a, -1, 1),
    0, p_max)``. Reward ``-|x - x*|^2 / (100 mm)^2``. ``terminated`` is always False; ``truncated``
    after ``horizon`` steps (10). Each episode starts at rest unless ``options["initial_pressures"]``
    (kPa) is given; ``options["target"]`` (mm) changes the target.

    Args:
        dynamics: ``"twin"`` (the physics twin), ``"twin:PLANT.toml"`` (a plant: a TOML file of
            TwinConfig fields, e.g. ``"twin:arms/stiff.toml"``) or the directory of a saved LSTM
            surrogate.
        target: target x* in mm; default: the paper's task 1, (0, 80, 740).
        task_seed: draw the target from the task distribution with this seed instead.
        obs_mode: ``"pressures"``, ``"pressures_position"`` or ``"goal"``.
        horizon: episode length H.
        delta_u_max_kpa: pressure change of a full action (kPa).
        reward_scale_mm: distance scale of the reward (mm).
        reward: ``"squared"`` (the paper's eq. 18, −d²/scale²) or ``"distance"`` (−d/scale).
        twin_config: twin parameters (dict of TwinConfig fields) for ``dynamics="twin"``.
        resample_task: draw a new reachable target from the task distribution at every reset
            (seeded by the episode), e.g. for goal-conditioned training.
        render_mode: only ``None`` (no rendering).
        allow_unreachable: accept a ``target`` the twin does not reach statically. By default such
            a target (here, in ``options["target"]`` or set on ``.target``) raises ``ValueError``
            naming the nearest reachable point and its distance, so "unreachable" is never
            mistaken for "failed to learn".
    """

    metadata: dict[str, Any] = {"render_modes": [], "render_fps": 10}

    def __init__(
        self,
        dynamics: str | os.PathLike[str] = "twin",
        target: Any = None,
        task_seed: int | None = None,
        obs_mode: str = "pressures",
        horizon: int = 10,
        delta_u_max_kpa: float = 100.0,
        reward_scale_mm: float = 100.0,
        twin_config: dict[str, Any] | None = None,
        resample_task: bool = False,
        render_mode: str | None = None,
        reward: str = "squared",
        allow_unreachable: bool = False,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode={render_mode!r}: pcm/Reach-v0 has no render modes")
        self.render_mode = None
        self._core = _pcm.ReachCore(
            _dynamics_arg(dynamics),
            target,
            _seed_arg(task_seed, "task_seed"),
            obs_mode,
            horizon,
            delta_u_max_kpa,
            reward_scale_mm,
            twin_config,
            bool(resample_task),
            reward=reward,
            allow_unreachable=bool(allow_unreachable),
        )
        self.observation_space, self.action_space = _spaces(self._core)
        self._seeded = False
        # A spec that recreates this environment, also when it was built without gymnasium.make
        # (gymnasium.make replaces it with its own).
        if ENV_ID in gym.registry:
            kwargs = {
                "dynamics": dynamics if isinstance(dynamics, str) else os.fspath(dynamics),
                "target": None if target is None else tuple(float(v) for v in np.ravel(target)),
                "task_seed": task_seed,
                "obs_mode": obs_mode,
                "horizon": horizon,
                "delta_u_max_kpa": delta_u_max_kpa,
                "reward_scale_mm": reward_scale_mm,
                "twin_config": twin_config,
                "resample_task": resample_task,
                "reward": reward,
                "allow_unreachable": allow_unreachable,
            }
            self.spec = dataclasses.replace(gym.spec(ENV_ID), kwargs=kwargs)

    @property
    def target(self) -> np.ndarray:
        """The current target x* (mm), a fresh float64 array."""
        return self._core.target

    @target.setter
    def target(self, value: Any) -> None:
        self._core.target = value

    @property
    def horizon(self) -> int:
        """Episode length H (steps)."""
        return self._core.horizon

    @property
    def p_max(self) -> float:
        """Upper pressure limit (kPa)."""
        return self._core.p_max

    @property
    def dt(self) -> float:
        """Control period (s)."""
        return self._core.dt

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at rest (or ``options["initial_pressures"]``, kPa).

        ``seed`` seeds the sensor noise of this episode and the stream of later unseeded resets.
        Returns ``(obs, info)``; ``info`` has ``position``, ``target``, ``error`` (mm, float64
        arrays), ``distance`` (mm), ``pressures`` (commanded, kPa) and ``t``.
        """
        seed = _seed_arg(seed)
        super().reset(seed=seed)
        if seed is None and not self._seeded:
            seed = int(self.np_random.integers(0, _SEED_HIGH))
        self._seeded = True
        initial = target = None
        if options:
            unknown = set(options) - _RESET_OPTIONS
            if unknown:
                raise ValueError(
                    f"unknown reset option(s) {sorted(unknown)}; known: {sorted(_RESET_OPTIONS)}"
                )
            initial = options.get("initial_pressures")
            target = options.get("target")
        return self._core.reset(seed, initial, target)

    def step(
        self, action: Any
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply one action (six floats in [-1, 1], clipped); see the class docs."""
        return self._core.step(action)


class VecReachEnv(VectorEnv):
    """``num_envs`` reaching environments (each like `ReachEnv`) stepped in one native call.

    Arms run in parallel (rayon, GIL released). Each arm has its own target (``targets`` of shape
    (num_envs, 3) or one (3,) target for all; or ``task_seed`` to draw them from the task
    distribution). ``reset(seed=s)`` seeds arm i with ``s + i``, as Gymnasium's vector envs do.
    Targets the twin does not reach statically raise ``ValueError`` (naming the arm, the nearest
    reachable point and its distance) unless ``allow_unreachable=True``.

    Autoreset follows ``metadata["autoreset_mode"]`` exactly: ``NEXT_STEP`` (default) resets an
    arm on the step after it ended (its action is ignored, reward 0, flags False); ``SAME_STEP``
    resets it in the ending step and puts the last observation/info in ``info["final_obs"]`` /
    ``info["final_info"]``; ``DISABLED`` requires ``reset(options={"reset_mask": mask})``.
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        dynamics: str | os.PathLike[str] = "twin",
        targets: Any = None,
        task_seed: int | None = None,
        obs_mode: str = "pressures",
        horizon: int = 10,
        delta_u_max_kpa: float = 100.0,
        reward_scale_mm: float = 100.0,
        twin_config: dict[str, Any] | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        reward: str = "squared",
        allow_unreachable: bool = False,
        **kwargs: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode={render_mode!r}: pcm/Reach-v0 has no render modes")
        if "target" in kwargs:  # gymnasium.make_vec passes the single env's kwargs
            if targets is not None:
                raise ValueError("give either target or targets, not both")
            targets = kwargs.pop("target")
        if kwargs:
            raise TypeError(f"unexpected keyword argument(s) {sorted(kwargs)}")
        mode = AutoresetMode(autoreset_mode)
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise TypeError(f"num_envs must be an int, got {type(num_envs).__name__}")
        self._core = _pcm.VecCore(
            int(num_envs),
            _dynamics_arg(dynamics),
            targets,
            _seed_arg(task_seed, "task_seed"),
            obs_mode,
            horizon,
            delta_u_max_kpa,
            reward_scale_mm,
            twin_config,
            mode.value,
            reward=reward,
            allow_unreachable=bool(allow_unreachable),
        )
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.render_mode = None
        self.num_envs = int(num_envs)
        self.single_observation_space, self.single_action_space = _spaces(self._core)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._seeded = False

    @property
    def targets(self) -> np.ndarray:
        """Targets of all arms, (num_envs, 3) float64 in mm."""
        return self._core.targets

    @targets.setter
    def targets(self, value: Any) -> None:
        self._core.targets = value

    @property
    def horizon(self) -> int:
        """Episode length H (steps)."""
        return self._core.horizon

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all arms (or those in ``options["reset_mask"]``); returns ``(obs, info)``.

        ``seed``: None, an int (arm i gets ``seed + i``) or a list of per-arm seeds/None.
        ``options["targets"]`` sets new targets first.
        """
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
            base = _seed_arg(seed)
            assert base is not None
            seeds = [base + i for i in range(n)]
        elif isinstance(seed, (list, tuple)):
            if len(seed) != n:
                raise ValueError(f"a list of seeds must have length num_envs={n}, got {len(seed)}")
            seeds = [_seed_arg(s) for s in seed]
        else:
            raise TypeError(f"seed must be None, an int or a list, got {type(seed).__name__}")
        super().reset(seed=seeds[0] if isinstance(seed, (int, np.integer)) else None)
        if not self._seeded:
            seeds = [
                int(self.np_random.integers(0, _SEED_HIGH)) if s is None else s for s in seeds
            ]
        self._seeded = True
        mask = None
        if options:
            options = dict(options)
            if "reset_mask" in options:
                mask = options.pop("reset_mask")
                if not isinstance(mask, np.ndarray):
                    raise TypeError(f"options['reset_mask'] must be a numpy array, got {type(mask)}")
                if mask.shape != (n,):
                    raise ValueError(f"options['reset_mask'] must have shape ({n},), got {mask.shape}")
                if mask.dtype != np.bool_:
                    raise TypeError(f"options['reset_mask'] must have dtype bool, got {mask.dtype}")
                if not mask.any():
                    raise ValueError("options['reset_mask'] must select at least one environment")
            if "targets" in options:
                self._core.targets = options.pop("targets")
            if options:
                raise ValueError(
                    f"unknown reset option(s) {sorted(options)}; known: ['reset_mask', 'targets']"
                )
        return self._core.reset(seeds, None if mask is None else mask.tolist())

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step all arms with ``actions`` of shape (num_envs, 6)."""
        (obs, rewards, terminated, truncated, info, autoreset, final_obs, final_info) = (
            self._core.step(actions)
        )
        if final_obs is not None:
            ended = autoreset
            fo = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                fo[i] = final_obs[i]
            info["final_obs"] = fo
            info["_final_obs"] = ended.copy()
            info["final_info"] = final_info
            info["_final_info"] = ended.copy()
        return obs, rewards, terminated, truncated, info
