"""`pcm.read_log`: MCAP logs read by pcm-log's Rust reader into NumPy arrays per topic and field,
checked against the official `mcap` Python reader; cut-off files recovered with a warning; bad
files raise errors naming the file.

Files come from the pcm-log `sample_log` example (every channel; built with cargo if missing)
and from `pcm adapt` (``PCM_BIN``).
"""

from __future__ import annotations

import json
import math
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest

import pcm

from pcm_paths import pcm_bin, sample_log_bin  # noqa: E402


@pytest.fixture(scope="module", params=["zstd", "none"])
def sample(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    exe = sample_log_bin()
    if exe is None:
        pytest.skip("cannot find or build the pcm-log sample_log example")
    path = tmp_path_factory.mktemp("logs") / f"sample-{request.param}.mcap"
    subprocess.run([str(exe), str(path), request.param, "200"], check=True, capture_output=True)
    return path


def flatten(prefix: str, v: object, out: dict[str, object]) -> None:
    if isinstance(v, dict):
        for k, x in v.items():
            flatten(f"{prefix}.{k}" if prefix else k, x, out)
    elif isinstance(v, list):
        for i, x in enumerate(v):
            flatten(f"{prefix}[{i}]", x, out)
    else:
        out[prefix] = v


def as_float(v: object) -> float:
    if isinstance(v, str):
        return {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}[v]
    return float(v)  # type: ignore[arg-type]


def test_every_topic_and_field_matches_the_mcap_package(sample: Path) -> None:
    reader = pytest.importorskip("mcap.reader")
    data = pcm.read_log(sample)
    expected: dict[str, list[tuple[int, dict[str, object]]]] = {}
    with open(sample, "rb") as f:
        for _, channel, message in reader.make_reader(f).iter_messages(log_time_order=False):
            row: dict[str, object] = {}
            flatten("", json.loads(message.data), row)
            expected.setdefault(channel.topic, []).append((message.log_time, row))
    assert set(data) == set(expected)
    assert {"/pcm/command", "/pcm/position", "/train/metrics"} <= set(data)
    for topic, rows in expected.items():
        cols = data[topic]
        assert cols["log_time"].dtype == np.uint64
        np.testing.assert_array_equal(cols["log_time"], [t for t, _ in rows])
        names = {k for _, r in rows for k in r}
        assert set(cols) == names | {"log_time"}, topic
        for name in names:
            col = cols[name]
            assert len(col) == len(rows)
            values = [r.get(name) for _, r in rows]
            if col.dtype == np.float64:
                want = [math.nan if v is None else as_float(v) for v in values]
                np.testing.assert_array_equal(col, np.array(want), err_msg=f"{topic} {name}")
            else:
                assert col.dtype == object
                assert list(col) == values, f"{topic} {name}"


def test_position_columns_are_floats(sample: Path) -> None:
    pos = pcm.read_log(sample, topics=["/pcm/position"])
    assert list(pos) == ["/pcm/position"]
    cols = pos["/pcm/position"]
    for k in ("x", "y", "z"):
        assert cols[k].dtype == np.float64 and cols[k].shape == cols["log_time"].shape
    assert cols["source"].dtype == object


def test_cut_off_files_are_recovered_with_a_warning(sample: Path, tmp_path: Path) -> None:
    full = pcm.read_log(sample)
    buf = sample.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(buf[: len(buf) * 2 // 3])
    with pytest.warns(pcm.CutOffLogWarning, match="cut.mcap.*cut off at byte"):
        part = pcm.read_log(cut)
    assert part, "nothing recovered"
    for topic, cols in part.items():
        n = len(cols["log_time"])
        assert 0 < n <= len(full[topic]["log_time"])
        np.testing.assert_array_equal(cols["log_time"], full[topic]["log_time"][:n])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pcm.read_log(sample)  # a complete file: no warning


def test_bad_files_raise_errors_naming_the_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="missing.mcap"):
        pcm.read_log(tmp_path / "missing.mcap")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty.mcap"):
        pcm.read_log(empty)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, this is not MCAP at all")
    with pytest.raises(ValueError, match="junk.mcap.*not an MCAP file"):
        pcm.read_log(junk)
    with pytest.raises(TypeError):
        pcm.read_log(42)  # type: ignore[arg-type]


def test_as_dataframe(sample: Path) -> None:
    try:
        import pandas as pd
    except ImportError:
        with pytest.raises(ImportError, match="pandas"):
            pcm.read_log(sample, as_dataframe=True)
        return
    frames = pcm.read_log(sample, as_dataframe=True)
    arrays = pcm.read_log(sample)
    assert set(frames) == set(arrays)
    df = frames["/pcm/position"]
    assert isinstance(df, pd.DataFrame)
    assert len(df) == len(arrays["/pcm/position"]["log_time"])
    np.testing.assert_array_equal(df["x"].to_numpy(), arrays["/pcm/position"]["x"])


def test_adapt_log_holds_the_final_episode(tmp_path: Path) -> None:
    exe = pcm_bin()
    if exe is None or not exe.exists():
        pytest.skip("no pcm binary (set PCM_BIN or cargo build)")
    out = subprocess.run(
        [str(exe), "adapt", "--init", "random", "--updates", "1", "--json",
         "--log", "adapt.mcap", "--target", "0,80,740"],
        cwd=tmp_path, check=True, capture_output=True, text=True, timeout=600,
    )
    summary = json.loads(out.stdout)
    log = pcm.read_log(tmp_path / "adapt.mcap")
    pos = log["/pcm/position"]
    got = np.stack([pos["x"], pos["y"], pos["z"]], axis=1)
    np.testing.assert_array_equal(got, np.array(summary["final_positions"]))
    metrics = log["/train/metrics"]
    assert len(metrics["log_time"]) == len(summary["records"])
