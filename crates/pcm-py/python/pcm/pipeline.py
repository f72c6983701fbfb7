"""The pcm pipeline from Python, over the same Rust code as the CLI: babbling → surrogate →
meta-training → adaptation → evaluation.

Every long call releases the GIL (the work runs on a native thread), raises
``KeyboardInterrupt`` within a second of Ctrl-C, and takes an optional ``progress`` callback
that runs in the calling thread after each sample block, epoch, iteration or update (a
callback that returns ``False`` stops training cleanly after that step; one that raises stops
the call with its exception). Configurations are the CLI's (see `pcm.config`): a ``config``
dict in the shape of the command's TOML file, plus keyword fields laid on top.

>>> import pcm
>>> ds = pcm.babble(samples=2000, seed=1)                      # the twin, 200 s of babbling
>>> sur = pcm.Surrogate.train(ds, epochs=2, hidden=32)         # the LSTM surrogate
>>> run = pcm.meta_train("twin", out="runs/py", iterations=3, meta_batch=4)
>>> res = pcm.adapt(run.policy, "twin", pcm.PAPER_TASK_1, updates=10)
>>> res.max_abs_error_mm, res.history("max_abs_error_mm")
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pcm import _pcm
from pcm import config as _config
from pcm._pcm import Policy, Surrogate

__all__ = [
    "AdaptResult",
    "Dataset",
    "Evaluation",
    "MetaTrainResult",
    "adapt",
    "babble",
    "evaluate",
    "meta_train",
    "train_surrogate",
]

PathLike = str | os.PathLike[str]


def _twin_json(twin_config: Any) -> str | None:
    d = _config.as_dict(twin_config, "twin_config")
    return None if d is None else json.dumps(d, allow_nan=False)


def _dynamics(dynamics: Any) -> Any:
    return os.fspath(dynamics) if isinstance(dynamics, os.PathLike) else dynamics


@dataclass
class Dataset:
    """A babbling dataset (SPEC §4): ``t`` (N,) s, ``u`` (N, 6) commanded kPa, ``x`` (N, 3)
    measured mm, all float64, and a ``metadata`` dict (for `babble`: seed, samples, dt_s,
    dynamics, config, coverage). Pickles; `save_csv` writes the CLI's CSV."""

    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = np.ascontiguousarray(self.t, dtype=np.float64)
        self.u = np.ascontiguousarray(self.u, dtype=np.float64)
        self.x = np.ascontiguousarray(self.x, dtype=np.float64)
        n = self.t.shape[0] if self.t.ndim == 1 else -1
        if n < 0 or self.u.shape != (n, 6) or self.x.shape != (n, 3):
            raise ValueError(
                f"Dataset: t must be (N,), u (N, 6) and x (N, 3); got t {self.t.shape}, "
                f"u {self.u.shape}, x {self.x.shape}"
            )

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def load(cls, path: PathLike) -> Dataset:
        """Read a CSV dataset or a babbling run's MCAP log (as ``pcm train-dynamics --data``)."""
        t, u, x, meta = _pcm._read_dataset(os.fspath(path))
        return cls(t, u, x, json.loads(meta))

    def save_csv(self, path: PathLike) -> None:
        """Write ``t,u11,u12,u13,u21,u22,u23,x,y,z`` (the CLI's CSV), atomically."""
        _pcm._write_csv(self.t, self.u, self.x, os.fspath(path))

    def to_dataframe(self) -> Any:
        """The rows as a pandas DataFrame with the CSV's column names (needs pandas)."""
        import pandas as pd

        cols = {"t": self.t}
        for i, name in enumerate(("u11", "u12", "u13", "u21", "u22", "u23")):
            cols[name] = self.u[:, i]
        for i, name in enumerate("xyz"):
            cols[name] = self.x[:, i]
        return pd.DataFrame(cols)


def babble(
    dynamics: Any = None,
    *,
    config: Any = None,
    progress: Callable[[int, int], Any] | None = None,
    **fields: Any,
) -> Dataset:
    """Motor babbling (SPEC §4) as ``pcm babble`` does it, returned as a `Dataset`.

    ``config``: the ``"babble"`` configuration (``{"seed", "twin", "babble"}``, as
    ``pcm.config.load("babble.toml", "babble")`` gives it); keyword ``seed`` and ``twin`` set
    those keys, every other keyword is a field of ``babble`` (``samples``, ``hold_max``, ...).
    ``dynamics``: ``None`` (the config's twin), ``"twin:PLANT.toml"``, a `Twin`, ...
    ``progress(done, total)`` every 1000 samples.
    """
    cfg = _config.as_dict(config) or {}
    for k, v in fields.items():
        if k in ("seed", "twin"):
            cfg[k] = v
        else:
            cfg.setdefault("babble", {})[k] = v
    d = None if dynamics is None else _dynamics(dynamics)
    t, u, x, meta = _pcm._babble(d, json.dumps(cfg, allow_nan=False), progress)
    return Dataset(t, u, x, json.loads(meta))


def _dataset(dataset: Any) -> Dataset:
    if isinstance(dataset, Dataset):
        return dataset
    if isinstance(dataset, (str, os.PathLike)):
        return Dataset.load(dataset)
    if all(hasattr(dataset, k) for k in ("t", "u", "x")):
        return Dataset(dataset.t, dataset.u, dataset.x)
    raise TypeError(
        "dataset must be a pcm.Dataset, the path of a CSV/MCAP dataset, or an object with "
        f"t, u, x arrays; got {type(dataset).__name__}"
    )


def train_surrogate(
    dataset: Any,
    *,
    config: Any = None,
    progress: Callable[[dict[str, Any]], Any] | None = None,
    **fields: Any,
) -> Surrogate:
    """Train the LSTM surrogate (SPEC §5) as ``pcm train-dynamics`` does (``Surrogate.train``).

    ``config``: the ``"train-dynamics"`` configuration (``{"preset", "train", "eval"}``);
    keyword ``preset`` (``"default"`` or ``"paper"``) sets it, every other keyword is a field
    of ``train`` (``epochs``, ``hidden``, ``lr``, ``variant``, ``seed``, ...).
    ``progress(epoch_report)`` after every epoch (keys ``epoch``, ``epochs``, ``lr``,
    ``train_loss``, ``train_rmse``, ``val_rmse_norm``, ``val_rmse_mm``, ``elapsed_s``);
    returning ``False`` stops after that epoch with the model so far. The result's
    ``metadata["training"]`` records the configuration and the final metrics.
    """
    ds = _dataset(dataset)
    cfg = _config.as_dict(config) or {}
    for k, v in fields.items():
        if k == "preset":
            cfg[k] = v
        else:
            cfg.setdefault("train", {})[k] = v
    return _pcm._train_surrogate(ds.t, ds.u, ds.x, json.dumps(cfg, allow_nan=False), progress)


@dataclass
class MetaTrainResult:
    """What `meta_train` returns: the meta-policy, one metrics dict per iteration of this call
    (``iteration``, ``pre_return``, ``post_return``, ``pre_distance_mm``,
    ``post_distance_mm``, ``step`` {accepted, kl, ...}, ``time_s``, ...), the output directory
    (checkpoint) and the MCAP log of this call."""

    policy: Policy
    metrics: list[dict[str, Any]]
    out: Path
    log: Path

    def history(self, key: str) -> np.ndarray:
        """One metric over the iterations as a float64 array (``"step.kl"`` reaches into
        ``step``)."""
        return np.array([_get(m, key) for m in self.metrics], dtype=np.float64)


def _get(d: Mapping[str, Any], key: str) -> Any:
    cur: Any = d
    for part in key.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            raise KeyError(key)
        cur = cur[part]
    return cur


def meta_train(
    dynamics: Any = "twin",
    *,
    out: PathLike,
    config: Any = None,
    progress: Callable[[dict[str, Any]], Any] | None = None,
    resume: bool = False,
    twin_config: Any = None,
    **fields: Any,
) -> MetaTrainResult:
    """MAML meta-training (SPEC §7) as ``pcm meta-train`` runs it.

    ``out`` gets the checkpoint (``policy.safetensors`` + ``policy.json``, every
    ``checkpoint_every`` iterations and at the end; `Policy.load` reads it) and the MCAP log
    ``train-NNNNN.mcap`` (`read_log` reads it). ``config``: the ``"meta-train"``
    configuration; keywords are its fields (``iterations``, ``meta_batch``, ``trajectories``,
    ``hidden``, ``seed``, ``first_order``, nested ``env``/``tasks`` dicts merged key by key).
    ``resume=True`` continues the checkpoint in ``out`` with its configuration (only
    ``iterations`` may be given). ``progress(metrics)`` after every iteration; returning
    ``False`` stops after it (with a checkpoint). On Ctrl-C the last checkpoint stays.
    ``dynamics``: ``"twin"``, ``"twin:PLANT.toml"``, a surrogate directory, a `Twin` or a
    `Surrogate`; ``twin_config`` sets the twin's fields for ``"twin"`` (and the workspace of a
    surrogate).
    """
    iterations = None
    if resume:
        extra = set(fields) - {"iterations"}
        if config is not None or extra:
            raise ValueError(
                "resume=True continues with the checkpoint's configuration: give no config "
                f"and no fields but iterations (got {sorted(extra) or 'config'})"
            )
        iterations = fields.get("iterations")
        cfg_json = None
    else:
        cfg = _config.merge(_config.as_dict(config) or {}, fields)
        cfg_json = json.dumps(cfg, allow_nan=False)
    pol, metrics, log = _pcm._meta_train(
        _dynamics(dynamics),
        _twin_json(twin_config),
        os.fspath(out),
        cfg_json,
        resume,
        iterations,
        progress,
    )
    return MetaTrainResult(pol, json.loads(metrics), Path(out), Path(log))


@dataclass
class AdaptResult:
    """What `adapt` returns (SPEC §8 metrics): the adapted policy (the input is unchanged),
    one record per policy (updates 0..U: ``update``, ``sampled_return``, ``eval_return``,
    ``error_mm``, ``max_abs_error_mm``, ``euclidean_error_mm``, ``elapsed_s``), the metrics
    of the last one, and the configuration used."""

    policy: Policy
    target: np.ndarray
    records: list[dict[str, Any]]
    updates_to_3mm: int | None
    updates_to_plateau: int
    final_error_mm: np.ndarray
    max_abs_error_mm: float
    euclidean_error_mm: float
    wall_s: float
    final_positions: np.ndarray
    config: dict[str, Any]

    def history(self, key: str) -> np.ndarray:
        """One field over the updates as an array (``"error_mm"`` gives (U + 1, 3))."""
        return np.array([r[key] for r in self.records], dtype=np.float64)


def adapt(
    policy: Policy | str,
    dynamics: Any,
    target: Any,
    *,
    config: Any = None,
    progress: Callable[[dict[str, Any]], Any] | None = None,
    twin_config: Any = None,
    allow_unreachable: bool = False,
    save: PathLike | None = None,
    **fields: Any,
) -> AdaptResult:
    """Adapt ``policy`` (a `Policy`, or ``"random"`` for the CLI's random initialisation) to
    ``target`` (x, y, z mm) on ``dynamics`` by REINFORCE, as ``pcm adapt`` does.

    ``config``: the ``"adapt"`` configuration; keywords are its fields (``updates``,
    ``trajectories``, ``lr``, ``optimizer``, ``seed``, ...). Without a config and without
    ``alpha``, the SGD step α is the policy's meta-training inner step (the CLI's rule). A
    target the workspace twin does not reach statically is a ``ValueError`` unless
    ``allow_unreachable``. ``progress(record)`` after every update. ``save``: also write the
    adapted policy there (as ``pcm adapt --save``).
    """
    cfg = _config.merge(_config.as_dict(config) or {}, fields)
    alpha_from_policy = config is None and "alpha" not in fields
    pol, summary, used = _pcm._adapt(
        policy,
        _dynamics(dynamics),
        _twin_json(twin_config),
        target,
        json.dumps(cfg, allow_nan=False),
        alpha_from_policy,
        allow_unreachable,
        progress,
    )
    s = json.loads(summary)
    if save is not None:
        pol.save(os.fspath(save))
    return AdaptResult(
        policy=pol,
        target=np.asarray(s["target"], dtype=np.float64),
        records=s["records"],
        updates_to_3mm=s["updates_to_3mm"],
        updates_to_plateau=s["updates_to_plateau"],
        final_error_mm=np.asarray(s["final_error_mm"], dtype=np.float64),
        max_abs_error_mm=float(s["max_abs_error_mm"]),
        euclidean_error_mm=float(s["euclidean_error_mm"]),
        wall_s=float(s["wall_s"]),
        final_positions=np.asarray(s["final_positions"], dtype=np.float64).reshape(-1, 3),
        config=json.loads(used),
    )


@dataclass
class Evaluation:
    """One mean-action episode (SPEC §8): its return, the final error x_H − x* per axis (mm),
    its max abs and Euclidean norm, and the tip positions (H, 3)."""

    ret: float
    error_mm: np.ndarray
    max_abs_error_mm: float
    euclidean_error_mm: float
    positions: np.ndarray


def evaluate(
    policy: Policy,
    dynamics: Any,
    target: Any,
    *,
    seed: int = 0,
    twin_config: Any = None,
    allow_unreachable: bool = False,
) -> Evaluation:
    """The deterministic (mean-action) episode of ``policy`` towards ``target`` on
    ``dynamics`` (e.g. a `Twin` with changed parameters: the transfer test), in the
    environment the policy was trained for; the same measure `adapt` records per update."""
    r = json.loads(
        _pcm._evaluate(
            policy, _dynamics(dynamics), _twin_json(twin_config), target, seed, allow_unreachable
        )
    )
    return Evaluation(
        ret=float(r["return"]),
        error_mm=np.asarray(r["error_mm"], dtype=np.float64),
        max_abs_error_mm=float(r["max_abs_error_mm"]),
        euclidean_error_mm=float(r["euclidean_error_mm"]),
        positions=np.asarray(r["positions"], dtype=np.float64).reshape(-1, 3),
    )
