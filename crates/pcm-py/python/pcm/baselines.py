"""Model-free baselines of the paper's Table 2: PPO and Actor–Critic (A2C) from stable-baselines3.

Install with the optional extra: ``pip install "pcm[baselines]"`` (stable-baselines3, and so
PyTorch). stable-baselines3 is imported only when a function here is called; without it the call
raises ``ImportError`` saying how to install it.

Settings (SPEC §8, the paper's section 4.4): PPO with clip ε = 0.2, policy learning rate
l_a = 1e-4, value learning rate l_c = 5e-3, one hidden layer of 256 units in both the policy and
the value network; A2C with the same learning rates and sizes. Everything the paper does not give
is stable-baselines3's default (PPO: n_steps 2048, batch 64, 10 epochs, γ = 0.99, GAE λ = 0.95,
Adam; A2C: n_steps 5, RMSprop, γ = 0.99, λ = 1), with tanh activations (SB3's default for these
policies). stable-baselines3 has one optimiser for the actor and the critic; the two rates are
parameter groups of that optimiser, the critic's at ``critic_lr / actor_lr`` times the actor's
(SB3's learning-rate schedule scales both).

The metric (SPEC §8): the final error x_H − x* of one episode of the deterministic (mean-action)
policy from rest, its max-abs and its Euclidean norm. A learning curve records it every
``eval_every`` interaction steps; the wall time reported excludes those evaluations.

>>> from pcm.baselines import train
>>> r = train("ppo", target=(0, 80, 740), dynamics="twin", total_timesteps=20_000)  # doctest: +SKIP
>>> r.max_abs_error_mm, r.wall_s, r.interaction_steps  # doctest: +SKIP
"""

from __future__ import annotations

import copy
import dataclasses
import os
import time
from typing import Any, Sequence

import numpy as np

from pcm.env import ReachEnv

ALGOS = ("ppo", "a2c")
"""The algorithms `train` knows."""

PAPER_ACTOR_LR = 1e-4
"""The paper's policy-network learning rate l_a (PPO and Actor–Critic)."""
PAPER_CRITIC_LR = 5e-3
"""The paper's value-network learning rate l_c (PPO and Actor–Critic)."""
PAPER_HIDDEN = 256
"""Units of the one hidden layer of the paper's policy and value networks."""
PAPER_CLIP = 0.2
"""The paper's PPO clipping parameter ε."""

_INSTALL_HINT = (
    "pcm.baselines needs stable-baselines3 (and PyTorch): pip install 'pcm[baselines]' "
    "(or pip install stable-baselines3)"
)


def _sb3() -> Any:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError as e:  # pragma: no cover - exercised only without SB3
        raise ImportError(_INSTALL_HINT) from e
    return stable_baselines3


@dataclasses.dataclass
class CurvePoint:
    """The deterministic policy's final error after ``interaction_steps`` steps of training."""

    interaction_steps: int
    wall_s: float
    max_abs_error_mm: float
    euclidean_error_mm: float


@dataclasses.dataclass
class BaselineResult:
    """What `train` returns: the SPEC §8 metrics of the trained policy and its learning curve.

    Attributes:
        method: ``"ppo"`` or ``"a2c"``.
        dynamics: the dynamics trained and evaluated on (``"twin"``, ``"twin:FILE"`` or a
            surrogate directory).
        target_mm: the target x*.
        wall_s: training wall time (s), the evaluations of the learning curve excluded.
        interaction_steps: environment steps of training (SB3's ``num_timesteps``).
        episodes: training episodes (``interaction_steps / horizon``).
        final_error_mm: x_H − x* of the final deterministic episode (mm, per axis).
        max_abs_error_mm: its max-abs value (the paper's figure).
        euclidean_error_mm: its Euclidean norm.
        positions_mm: the tip after each step of that episode (H × 3).
        curve: the same metric every ``eval_every`` steps, and at the end.
        settings: the algorithm's settings as passed to stable-baselines3.
        model: the trained stable-baselines3 model (not serialised by `to_dict`).
    """

    method: str
    dynamics: str
    target_mm: list[float]
    wall_s: float
    interaction_steps: int
    episodes: int
    final_error_mm: list[float]
    max_abs_error_mm: float
    euclidean_error_mm: float
    positions_mm: list[list[float]]
    curve: list[CurvePoint]
    settings: dict[str, Any]
    model: Any = dataclasses.field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (without the model)."""
        d = dataclasses.asdict(dataclasses.replace(self, model=None))
        d.pop("model")
        return d


def evaluate(model: Any, env: ReachEnv, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """One episode of ``model``'s deterministic policy on ``env`` from rest (reset with ``seed``).

    Returns ``(error, positions)``: x_H − x* (mm, shape (3,)) and the tip after each step (H × 3).
    """
    obs, info = env.reset(seed=seed)
    positions = []
    done = False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        positions.append(np.asarray(info["position"], dtype=float))
        done = terminated or truncated
    return np.asarray(info["error"], dtype=float), np.asarray(positions)


def _settings(algo: str, seed: int, overrides: dict[str, Any] | None) -> dict[str, Any]:
    """The paper's settings where it gives them, SB3's defaults otherwise, then ``overrides``."""
    s: dict[str, Any] = {
        "learning_rate": PAPER_ACTOR_LR,
        "seed": seed,
        "device": "cpu",
        "policy_kwargs": {
            "net_arch": {"pi": [PAPER_HIDDEN], "vf": [PAPER_HIDDEN]},
            "critic_lr_scale": PAPER_CRITIC_LR / PAPER_ACTOR_LR,
        },
    }
    if algo == "ppo":
        s["clip_range"] = PAPER_CLIP
    for k, v in (overrides or {}).items():
        if k == "policy_kwargs":
            s["policy_kwargs"] = {**s["policy_kwargs"], **v}
        else:
            s[k] = v
    return s


def _classes(algo: str) -> tuple[type, type]:
    """The SB3 algorithm subclass with split actor/critic learning rates, and its policy class."""
    sb3 = _sb3()
    from stable_baselines3.common.policies import ActorCriticPolicy

    class SplitLrPolicy(ActorCriticPolicy):
        """ActorCriticPolicy whose optimiser has two parameter groups: the actor (policy net,
        action head, log-std) at the learning rate and the critic (value net and head) at
        ``critic_lr_scale`` times it."""

        def __init__(self, *args: Any, critic_lr_scale: float = 1.0, **kwargs: Any) -> None:
            self.critic_lr_scale = float(critic_lr_scale)
            super().__init__(*args, **kwargs)

        def _build(self, lr_schedule: Any) -> None:
            super()._build(lr_schedule)
            critic = list(self.mlp_extractor.value_net.parameters()) + list(
                self.value_net.parameters()
            )
            ids = {id(p) for p in critic}
            actor = [p for p in self.parameters() if id(p) not in ids]
            lr = lr_schedule(1)
            self.optimizer = self.optimizer_class(
                [
                    {"params": actor, "lr": lr, "lr_scale": 1.0},
                    {"params": critic, "lr": lr * self.critic_lr_scale, "lr_scale": self.critic_lr_scale},
                ],
                lr=lr,
                **self.optimizer_kwargs,
            )

        def _get_constructor_parameters(self) -> dict[str, Any]:
            d = super()._get_constructor_parameters()
            d["critic_lr_scale"] = self.critic_lr_scale
            return d

    base = {"ppo": sb3.PPO, "a2c": sb3.A2C}[algo]

    class Algo(base):  # type: ignore[misc, valid-type]
        """SB3's algorithm with the learning-rate schedule applied per parameter group."""

        def _update_learning_rate(self, optimizers: Any) -> None:
            super()._update_learning_rate(optimizers)
            for opt in optimizers if isinstance(optimizers, list) else [optimizers]:
                for g in opt.param_groups:
                    g["lr"] = g["lr"] * g.get("lr_scale", 1.0)

    Algo.__name__ = Algo.__qualname__ = base.__name__
    return Algo, SplitLrPolicy


def _plain(v: Any) -> Any:
    """`v` with everything JSON cannot hold (classes, functions) written as its name or repr."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, type):
        return f"{v.__module__}.{v.__qualname__}"
    return repr(v)


def _errors(e: np.ndarray) -> tuple[float, float]:
    return float(np.max(np.abs(e))), float(np.linalg.norm(e))


def train(
    algo: str = "ppo",
    target: Sequence[float] = (0.0, 80.0, 740.0),
    dynamics: str | os.PathLike[str] = "twin",
    total_timesteps: int = 100_000,
    seed: int = 0,
    eval_every: int | None = None,
    eval_seed: int = 12345,
    algo_kwargs: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    torch_threads: int | None = 1,
    verbose: int = 0,
) -> BaselineResult:
    """Train PPO or A2C (stable-baselines3) on ``pcm/Reach-v0`` for one target and measure it.

    Args:
        algo: ``"ppo"`` or ``"a2c"``.
        target: the target x* (mm); it must be statically reachable (see `ReachEnv`).
        dynamics: ``"twin"``, ``"twin:PLANT.toml"`` or a surrogate directory (as `ReachEnv`).
        total_timesteps: training budget in environment steps (SB3 rounds it up to whole
            rollouts of ``n_steps``).
        seed: seed of SB3 (network initialisation, sampling) and of the training environment.
        eval_every: record the deterministic policy's error every this many steps (default:
            ``total_timesteps // 20``; 0 for the final evaluation only).
        eval_seed: reset seed of every evaluation episode (sensor noise).
        algo_kwargs: override or add SB3 arguments (e.g. ``{"n_steps": 64}``); ``policy_kwargs``
            is merged into the paper's.
        env_kwargs: extra `ReachEnv` arguments (``obs_mode``, ``horizon``, ...).
        torch_threads: ``torch.set_num_threads`` for the run (None: leave it).
        verbose: SB3's verbosity.

    Returns:
        A `BaselineResult`.

    Raises:
        ImportError: stable-baselines3 is not installed.
        ValueError: unknown ``algo``, a bad budget, or a bad target/dynamics (from `ReachEnv`).
    """
    if algo not in ALGOS:
        raise ValueError(f"algo={algo!r}: expected one of {ALGOS}")
    if isinstance(total_timesteps, bool) or not isinstance(total_timesteps, (int, np.integer)):
        raise TypeError(f"total_timesteps must be an int, got {type(total_timesteps).__name__}")
    if total_timesteps < 1:
        raise ValueError(f"total_timesteps={total_timesteps}: expected ≥ 1")
    if eval_every is None:
        eval_every = max(1, int(total_timesteps) // 20)
    if eval_every < 0:
        raise ValueError(f"eval_every={eval_every}: expected ≥ 0")
    Algo, Policy = _classes(algo)
    from stable_baselines3.common.callbacks import BaseCallback

    if torch_threads is not None:
        import torch

        torch.set_num_threads(int(torch_threads))

    dyn = os.fspath(dynamics) if isinstance(dynamics, os.PathLike) else dynamics
    tgt = tuple(float(v) for v in target)
    env = ReachEnv(dynamics=dyn, target=tgt, **(env_kwargs or {}))
    eval_env = ReachEnv(dynamics=dyn, target=tgt, **(env_kwargs or {}))
    env.reset(seed=seed)
    settings = _settings(algo, seed, algo_kwargs)
    # SB3 may add to the kwargs it is given (A2C sets policy_kwargs["optimizer_class"]).
    model = Algo(Policy, env, verbose=verbose, **copy.deepcopy(settings))

    curve: list[CurvePoint] = []
    clock = {"eval_s": 0.0, "t0": 0.0, "next": eval_every}

    def record(steps: int) -> None:
        t = time.perf_counter()
        e, _ = evaluate(model, eval_env, eval_seed)
        m, n = _errors(e)
        curve.append(CurvePoint(int(steps), t - clock["t0"] - clock["eval_s"], m, n))
        clock["eval_s"] += time.perf_counter() - t

    class Curve(BaseCallback):
        # At the start of a rollout the policy is the one trained on every step so far.
        def _on_rollout_start(self) -> None:
            if eval_every and 0 < self.num_timesteps and self.num_timesteps >= clock["next"]:
                record(self.num_timesteps)
                while clock["next"] <= self.num_timesteps:
                    clock["next"] += eval_every

        def _on_step(self) -> bool:
            return True

    clock["t0"] = time.perf_counter()
    record(0)
    model.learn(total_timesteps=int(total_timesteps), callback=Curve())
    wall = time.perf_counter() - clock["t0"] - clock["eval_s"]
    steps = int(model.num_timesteps)
    e, positions = evaluate(model, eval_env, eval_seed)
    m, n = _errors(e)
    if curve and curve[-1].interaction_steps == steps:
        curve.pop()
    curve.append(CurvePoint(steps, wall, m, n))
    shown = _plain(settings)
    shown["algorithm"] = type(model).__mro__[1].__module__ + "." + type(model).__name__
    return BaselineResult(
        method=algo,
        dynamics=dyn,
        target_mm=list(tgt),
        wall_s=wall,
        interaction_steps=steps,
        episodes=steps // eval_env.horizon,
        final_error_mm=[float(v) for v in e],
        max_abs_error_mm=m,
        euclidean_error_mm=n,
        positions_mm=positions.tolist(),
        curve=curve,
        settings=shown,
        model=model,
    )


__all__ = [
    "ALGOS",
    "BaselineResult",
    "CurvePoint",
    "PAPER_ACTOR_LR",
    "PAPER_CLIP",
    "PAPER_CRITIC_LR",
    "PAPER_HIDDEN",
    "evaluate",
    "train",
]
