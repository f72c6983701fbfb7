"""MCAP logs written by pcm are read completely by the official `mcap` Python package, and every
message validates against its channel's JSON Schema (SPEC §9).

Files come from the `pcm` CLI (``PCM_BIN``; `pcm babble` once its help mentions an MCAP log) and
from the `sample_log` example of the pcm-log crate (every channel, every compression), which is
built with cargo if it is not there yet.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
from pathlib import Path

import pytest

mcap_reader = pytest.importorskip("mcap.reader")
jsonschema = pytest.importorskip("jsonschema")

from pcm_paths import pcm_bin, sample_log_bin  # noqa: E402
SPEC_TOPICS = {
    "/pcm/command",
    "/pcm/pressure",
    "/pcm/position",
    "/pcm/target",
    "/pcm/safety",
    "/pcm/episode",
    "/train/metrics",
    "/hw/raw",
}
# The arm's Foxglove scene (SPEC §13), written by the commands that run the twin or the arm.
FOXGLOVE_TOPICS = {"/scene", "/tf"}
NON_FINITE = {"NaN", "Infinity", "-Infinity"}


def babble_command(out_dir: Path) -> list[str] | None:
    """`pcm babble` with a small sample count and its MCAP log in `out_dir`, if it logs."""
    pcm = pcm_bin()
    if pcm is None or not pcm.exists():
        return None
    help_text = subprocess.run(
        [str(pcm), "babble", "--help"], capture_output=True, text=True
    ).stdout
    if "mcap" not in help_text.lower():
        return None
    cmd = [str(pcm), "babble"]
    options = set(re.findall(r"--[a-z][a-z0-9-]*", help_text))
    for flag in ("--samples", "--n-samples", "--num-samples"):
        if flag in options:
            cmd += [flag, "300"]
            break
    for flag in ("--seed",):
        if flag in options:
            cmd += [flag, "1"]
    for flag in ("--out-dir", "--run-dir", "--dir"):
        if flag in options:
            return cmd + [flag, str(out_dir)]
    for flag in ("--mcap", "--log"):
        if flag in options:
            cmd += [flag, str(out_dir / "babble.mcap")]
            for out in ("--out", "--output", "--csv"):
                if out in options:
                    cmd += [out, str(out_dir / "babble.csv")]
                    break
            return cmd
    return None


def generators() -> list[tuple[str, object]]:
    gens: list[tuple[str, object]] = []
    for comp in ("zstd", "lz4", "none"):
        gens.append((f"sample_log-{comp}", comp))
    gens.append(("pcm-babble", "babble"))
    return gens


def make_files(kind: object, out_dir: Path) -> list[Path]:
    if kind == "babble":
        cmd = babble_command(out_dir)
        if cmd is None:
            return []
        subprocess.run(cmd, check=True, capture_output=True, timeout=300)
        return sorted(out_dir.rglob("*.mcap"))
    exe = sample_log_bin()
    assert exe is not None, "cannot find or build the pcm-log sample_log example (needs cargo)"
    path = out_dir / f"sample-{kind}.mcap"
    subprocess.run([str(exe), str(path), str(kind), "350"], check=True, capture_output=True)
    return [path]


def available() -> list[str]:
    """Generator names whose files can be produced in this build (babble only once it logs)."""
    names = [n for n, k in generators() if k != "babble"]
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        if babble_command(Path(d)) is not None:
            names.append("pcm-babble")
    return names


def check_value_is_never_null(value: object, where: str) -> None:
    if value is None:
        raise AssertionError(f"{where}: null in a pcm message")
    if isinstance(value, dict):
        for k, v in value.items():
            check_value_is_never_null(v, f"{where}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            check_value_is_never_null(v, f"{where}[{i}]")
    elif isinstance(value, float):
        assert math.isfinite(value), f"{where}: non-finite JSON number"


@pytest.mark.parametrize("name", available())
def test_logs_read_completely_and_validate(name: str, tmp_path: Path) -> None:
    kind = dict(generators())[name]
    files = make_files(kind, tmp_path)
    assert files, f"{name} produced no MCAP file"
    for path in files:
        validators: dict[int, object] = {}
        counts: dict[str, int] = {}
        saw_non_finite = False
        with open(path, "rb") as f:
            reader = mcap_reader.make_reader(f)
            summary = reader.get_summary()
            assert summary is not None, f"{path}: no summary (file not finished)"
            assert summary.statistics is not None
            last_time = -1
            n = 0
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                n += 1
                assert channel.topic in SPEC_TOPICS | FOXGLOVE_TOPICS, channel.topic
                assert channel.message_encoding == "json"
                assert schema is not None and schema.encoding == "jsonschema"
                assert message.log_time >= last_time, "log times must not decrease"
                last_time = message.log_time
                if schema.id not in validators:
                    doc = json.loads(schema.data)
                    cls = jsonschema.validators.validator_for(doc)
                    cls.check_schema(doc)
                    validators[schema.id] = cls(doc)
                value = json.loads(message.data)
                validators[schema.id].validate(value)
                check_value_is_never_null(value, channel.topic)
                saw_non_finite |= any(s in message.data.decode() for s in NON_FINITE)
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert n == summary.statistics.message_count, (n, summary.statistics)
            assert n > 0
        if name.startswith("sample_log"):
            # The sample writes every channel and NaN/±inf values, encoded as strings.
            assert set(counts) == SPEC_TOPICS, counts
            assert saw_non_finite


def test_schemas_reject_null_for_numbers(tmp_path: Path) -> None:
    """A NaN written as null (what serde_json would do) fails the schema."""
    [path] = make_files("zstd", tmp_path)
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if channel.topic == "/pcm/command":
                doc = json.loads(schema.data)
                value = json.loads(message.data)
                cls = jsonschema.validators.validator_for(doc)
                cls(doc).validate(value)
                value["requested_kpa"][5] = None
                with pytest.raises(jsonschema.ValidationError):
                    cls(doc).validate(value)
                value["requested_kpa"][5] = "nan"
                with pytest.raises(jsonschema.ValidationError):
                    cls(doc).validate(value)
                return
    raise AssertionError("no /pcm/command message")
