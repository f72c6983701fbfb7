"""A pure-NumPy Gymnasium version of the pcm reaching environment, written the way a Python user
would write it, as the baseline for the native `pcm` environments — and the benchmark that
compares them in one run.

The model is the twin's *kinematic* layer only: the asymmetric first-order pressure lag, a
linear pressure-to-contraction map for each McKibben muscle, the muscle-length-to-Clarke map and
the constant-curvature kinematics of SPEC §3 for two sections, plus camera noise. It has no
mechanics substeps, no Tondu–Lopez forces and no hysteresis, so per step it does *less* work
than the native twin: the speed ratios below favour NumPy.

Run the comparison (prints a Markdown table):

    python bench/numpy_env.py            # needs `pcm` installed (pip install ./crates/pcm-py)
    python bench/numpy_env.py --quick    # shorter runs
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

P_MAX = 600.0  # kPa
DT = 0.1  # s
TAU_FILL, TAU_EXHAUST = 0.1, 0.2  # s
L0 = 415.0  # mm, section rest length
D = 37.5  # mm, muscle pitch radius
MAX_CONTRACTION = 0.05  # fraction of L0 at p_max (kinematic stand-in for the force balance)
PSI = np.deg2rad([90.0, 210.0, 330.0])
COS, SIN = np.cos(PSI), np.sin(PSI)
NOISE_MM = 0.5
HORIZON = 10
DU_MAX = 100.0  # kPa
REWARD_SCALE = 100.0  # mm


def sections(l: np.ndarray) -> tuple[np.ndarray, ...]:
    """Clarke coordinates and bend functions of the sections from muscle lengths (mm), shape
    (..., 2, 3): s = mean(l), dx = -(2/3) sum l cos psi, dy = -(2/3) sum l sin psi,
    f2 = sin(theta)/theta, g = (1 - cos(theta))/theta^2, Taylor series near straight."""
    s = l.mean(axis=-1)
    dx = -(2.0 / 3.0) * (l @ COS)
    dy = -(2.0 / 3.0) * (l @ SIN)
    u = (dx * dx + dy * dy) / (D * D)
    theta = np.sqrt(u)
    small = theta < 1e-2
    safe = np.where(small, 1.0, theta)
    f2 = np.where(small, 1.0 - u / 6.0, np.sin(safe) / safe)
    g = np.where(small, 0.5 - u / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    return s, dx, dy, f2, g


def tip(pressures: np.ndarray) -> np.ndarray:
    """Tip (mm) of the two-section arm for muscle pressures (kPa), shape (..., 6):
    tip = p1 + R1 p2 with p = s [dx g / d, dy g / d, f2] and R1 v = v + f2 (w x v) + g w x (w x v),
    w = (-dy1, dx1, 0) / d (no-twist constant curvature, SPEC section 3)."""
    lengths = L0 * (1.0 - MAX_CONTRACTION * pressures / P_MAX)
    s, dx, dy, f2, g = sections(lengths.reshape(*pressures.shape[:-1], 2, 3))
    c = s * g / D
    p1x, p1y, p1z = (c * dx)[..., 0], (c * dy)[..., 0], (s * f2)[..., 0]
    px, py, pz = (c * dx)[..., 1], (c * dy)[..., 1], (s * f2)[..., 1]
    wx, wy = -dy[..., 0] / D, dx[..., 0] / D  # w = (wx, wy, 0)
    ax, ay, az = wy * pz, -wx * pz, wx * py - wy * px  # w x p2
    bx, by, bz = wy * az, -wx * az, wx * ay - wy * ax  # w x (w x p2)
    k1, k2 = f2[..., 0], g[..., 0]
    return np.stack(
        [p1x + px + k1 * ax + k2 * bx, p1y + py + k1 * ay + k2 * by, p1z + pz + k1 * az + k2 * bz],
        axis=-1,
    )


class NumpyReachEnv(gym.Env):
    """One arm, NumPy throughout (the reference a Python user would write)."""

    metadata = {"render_modes": []}

    def __init__(self, target=(0.0, 80.0, 740.0)) -> None:
        self.target = np.asarray(target, dtype=np.float64)
        self.observation_space = spaces.Box(0.0, 1.0, (6,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.u = np.zeros(6)
        self.p = np.zeros(6)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.u = np.zeros(6)
        self.p = np.zeros(6)
        self.t = 0
        x = tip(self.p) + self.np_random.normal(0.0, NOISE_MM, 3)
        return (self.u / P_MAX).astype(np.float32), {"position": x}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (6,):
            raise ValueError(f"action must have shape (6,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("non-finite action")
        self.u = np.clip(self.u + DU_MAX * np.clip(a, -1.0, 1.0), 0.0, P_MAX)
        tau = np.where(self.u > self.p, TAU_FILL, TAU_EXHAUST)
        self.p = self.p + (self.u - self.p) * (1.0 - np.exp(-DT / tau))
        x = tip(self.p) + self.np_random.normal(0.0, NOISE_MM, 3)
        err = x - self.target
        reward = -float(err @ err) / REWARD_SCALE**2
        self.t += 1
        info = {"position": x, "target": self.target.copy(), "distance": float(np.sqrt(err @ err)), "error": err}
        return (self.u / P_MAX).astype(np.float32), reward, False, self.t >= HORIZON, info


class NumpyVecReachEnv:
    """B arms as NumPy arrays, stepped together (the batched reference)."""

    def __init__(self, num_envs: int, seed: int = 0) -> None:
        self.n = num_envs
        self.target = np.tile([0.0, 80.0, 740.0], (num_envs, 1))
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self):
        self.u = np.zeros((self.n, 6))
        self.p = np.zeros((self.n, 6))
        self.t = 0
        return (self.u / P_MAX).astype(np.float32), {}

    def step(self, actions):
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.n, 6) or not np.all(np.isfinite(a)):
            raise ValueError("bad actions")
        self.u = np.clip(self.u + DU_MAX * np.clip(a, -1.0, 1.0), 0.0, P_MAX)
        tau = np.where(self.u > self.p, TAU_FILL, TAU_EXHAUST)
        self.p += (self.u - self.p) * (1.0 - np.exp(-DT / tau))
        x = tip(self.p) + self.rng.normal(0.0, NOISE_MM, (self.n, 3))
        err = x - self.target
        rewards = -np.einsum("ij,ij->i", err, err) / REWARD_SCALE**2
        self.t += 1
        trunc = np.full(self.n, self.t >= HORIZON)
        if self.t >= HORIZON:
            self.reset()
        info = {"position": x, "error": err}
        return (self.u / P_MAX).astype(np.float32), rewards, np.zeros(self.n, bool), trunc, info


def _rate(fn, steps_per_call: int, seconds: float) -> float:
    """Calls of `fn` per second × steps_per_call, over about `seconds`."""
    fn()
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(50):
            fn()
        n += 50
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n * steps_per_call / dt


def _single_loop(env: Any, action: np.ndarray):
    state = {"t": 0}
    env.reset(seed=0)

    def one() -> None:
        if state["t"] == HORIZON:
            env.reset()
            state["t"] = 0
        env.step(action)
        state["t"] += 1

    return one


def _vec_loop(env: Any, actions: np.ndarray):
    env.reset(seed=0) if hasattr(env, "single_action_space") else env.reset()
    return lambda: env.step(actions)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs (0.3 s each, 3 repeats)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=1.0)
    args = parser.parse_args()
    if args.quick:
        args.repeats, args.seconds = 3, 0.3
    import pcm  # noqa: F401 - registers pcm/Reach-v0

    a1 = np.full(6, 0.1, np.float32)
    cases: list[tuple[str, Any, int]] = [
        ("numpy ReachEnv.step", lambda: _single_loop(NumpyReachEnv(), a1), 1),
        ("pcm ReachEnv.step", lambda: _single_loop(pcm.ReachEnv(), a1), 1),
        ("pcm gymnasium.make(...).step", lambda: _single_loop(gym.make("pcm/Reach-v0"), a1), 1),
    ]
    for b in (64, 256, 1024):
        ab = np.full((b, 6), 0.1, np.float32)
        cases.append((f"numpy vec B={b}", lambda b=b, ab=ab: _vec_loop(NumpyVecReachEnv(b), ab), b))
        cases.append((f"pcm VecReachEnv B={b}", lambda b=b, ab=ab: _vec_loop(pcm.VecReachEnv(b), ab), b))
    results: dict[str, float] = {}
    for name, make, per_call in cases:
        rates = [_rate(make(), per_call, args.seconds) for _ in range(args.repeats)]
        results[name] = statistics.median(rates)
    print("| case | steps/s (median) | × NumPy |")
    print("|---|---:|---:|")
    for name, rate in results.items():
        base = "numpy ReachEnv.step" if "B=" not in name else f"numpy vec B={name.split('B=')[1]}"
        print(f"| {name} | {rate:,.0f} | {rate / results[base]:.1f} |")


if __name__ == "__main__":
    main()
