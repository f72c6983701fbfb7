"""Configurations of the pipeline as plain dicts that round-trip with the CLI's TOML files.

Each *kind* is the ``--config FILE.toml`` of one ``pcm`` command, parsed by the same Rust serde
structs (unknown keys and out-of-range values are a ``ValueError`` naming the key):

- ``"babble"`` (``pcm babble``): ``{"seed", "twin": {...}, "babble": {...}}``
- ``"train-dynamics"`` (``pcm train-dynamics``): ``{"preset", "train": {...}, "eval": {...}}``
- ``"meta-train"`` (``pcm meta-train``): the fields of ``MamlConfig`` (``iterations``,
  ``meta_batch``, ``hidden``, ``env``, ``tasks``, ...)
- ``"adapt"`` (``pcm adapt``): the fields of ``AdaptConfig`` (``updates``, ``lr``, ...)
- ``"twin"`` (a plant file, ``twin:PLANT.toml``): the fields of ``TwinConfig``

>>> import pcm
>>> cfg = pcm.config.from_toml("updates = 5\\nlr = 0.002\\n", "adapt")
>>> cfg["updates"], cfg["trajectories"]          # the rest is defaulted
(5, 20)
>>> text = pcm.config.to_toml(cfg, "adapt")      # what `pcm adapt --config` reads

A config may also be a dataclass instance (converted with ``dataclasses.asdict``) or any
mapping.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pcm import _pcm

KINDS = ("babble", "train-dynamics", "meta-train", "adapt", "twin")

__all__ = ["KINDS", "as_dict", "check", "defaults", "from_toml", "load", "save", "to_toml"]


def as_dict(config: Any, what: str = "config") -> dict[str, Any] | None:
    """``config`` as a fresh dict: ``None`` stays ``None``; a dataclass instance goes through
    ``dataclasses.asdict``; a mapping is deep-copied. Anything else is a ``TypeError``."""
    if config is None:
        return None
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return dataclasses.asdict(config)
    if isinstance(config, Mapping):
        return copy.deepcopy(dict(config))
    raise TypeError(
        f"{what} must be a dict (or a dataclass instance) of field names to values, "
        f"got {type(config).__name__}"
    )


def _kind(kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"unknown configuration kind {kind!r}: expected one of {', '.join(KINDS)}")
    return kind


def _dumps(config: dict[str, Any], kind: str) -> str:
    try:
        return json.dumps(config, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{kind} config: {e}") from None


def defaults(kind: str) -> dict[str, Any]:
    """Every field of ``kind`` with its default (the CLI's defaults)."""
    return json.loads(_pcm._config_check(_kind(kind), None))


def check(config: Any, kind: str) -> dict[str, Any]:
    """``config`` completed with the defaults and validated, as a new dict."""
    d = as_dict(config) or {}
    return json.loads(_pcm._config_check(_kind(kind), _dumps(d, kind)))


def from_toml(text: str, kind: str) -> dict[str, Any]:
    """Parse TOML ``text`` as the CLI's ``--config`` of ``kind`` does; returns the complete
    configuration (defaults filled in)."""
    if not isinstance(text, str):
        raise TypeError(f"text must be TOML text (str), got {type(text).__name__}")
    return json.loads(_pcm._config_from_toml(_kind(kind), text))


def to_toml(config: Any, kind: str) -> str:
    """TOML text of ``config`` (completed with the defaults) that the CLI's ``--config`` of
    ``kind`` accepts; ``from_toml(to_toml(c, k), k) == check(c, k)``."""
    d = as_dict(config) or {}
    return _pcm._config_to_toml(_kind(kind), _dumps(d, kind))


def load(path: str | os.PathLike[str], kind: str) -> dict[str, Any]:
    """Read a TOML configuration file of ``kind``."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{p}: no such configuration file") from None
    try:
        return from_toml(text, kind)
    except ValueError as e:
        raise ValueError(f"{p}: {e}") from None


def save(config: Any, path: str | os.PathLike[str], kind: str) -> None:
    """Write ``config`` as a TOML file of ``kind`` (atomically: a temporary file, then a
    rename; a bad config never touches an existing file)."""
    text = to_toml(config, kind)
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent if str(p.parent) else ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` laid on it, nested dicts merged key by key (in place; returns
    ``base``)."""
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(base.get(k), dict):
            merge(base[k], v)
        else:
            base[k] = copy.deepcopy(v)
    return base
