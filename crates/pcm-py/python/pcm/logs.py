"""Reading pcm MCAP logs into NumPy arrays (or pandas DataFrames), with pcm-log's Rust reader."""

from __future__ import annotations

import os
import warnings
from typing import Any

from pcm import _pcm


class CutOffLogWarning(UserWarning):
    """The log has no footer (a crash, a full disk, a copy in progress): its messages were
    recovered up to the first incomplete record."""


def read_log(
    path: str | os.PathLike[str],
    as_dataframe: bool = False,
    topics: list[str] | None = None,
) -> dict[str, Any]:
    """Read an MCAP log written by pcm (``pcm babble``, ``meta-train``, ``adapt``, ``run-hw`` …).

    Returns a dict topic → dict of per-field NumPy arrays, one value per message: the fields
    flattened as Foxglove message paths (``x``, ``requested_kpa[0]``, ``metrics.loss``), float64
    where every value is numeric (``"NaN"``/``"Infinity"`` markers become the floats, booleans
    1/0, a field a message lacks NaN), object arrays otherwise (strings), and ``log_time``
    (uint64, ns). With ``as_dataframe=True`` each topic is a pandas DataFrame of those columns
    instead (needs pandas). ``topics`` keeps only the given topics.

    A cut-off file (no footer) is read up to its first incomplete record, with a
    `CutOffLogWarning` saying where. A missing file raises ``FileNotFoundError``, a file that is
    not a readable MCAP log ``ValueError``; both name the file.
    """
    if as_dataframe:
        try:
            import pandas as pd
        except ImportError as e:
            raise ImportError("read_log(as_dataframe=True) needs pandas: pip install pandas") from e
    data, status = _pcm.read_log(os.fspath(path))
    if status is not None:
        warnings.warn(
            f"{os.fspath(path)} is cut off at byte {status['at_byte']} of {status['file_len']} "
            f"({status['reason']}); recovered {status['messages']} messages before it",
            CutOffLogWarning,
            stacklevel=2,
        )
    if topics is not None:
        data = {t: data[t] for t in topics if t in data}
    if as_dataframe:
        return {t: pd.DataFrame(cols) for t, cols in data.items()}
    return data
