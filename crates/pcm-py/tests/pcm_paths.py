"""Where the tests find the binaries they drive: the `pcm` CLI and pcm-log's `sample_log`
example (pytest puts this directory on sys.path, so test modules import it by name)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]


def pcm_bin() -> Path | None:
    """`$PCM_BIN`, else the workspace's release or debug `pcm`, else None."""
    env = os.environ.get("PCM_BIN")
    if env:
        return Path(env)
    for profile in ("release", "debug"):
        p = REPO / "target" / profile / "pcm"
        if p.exists():
            return p
    return None


def sample_log_bin() -> Path | None:
    """The pcm-log `sample_log` example next to the pcm binary, built if needed."""
    candidates = []
    exe = pcm_bin()
    if exe is not None:
        candidates.append(exe.parent / "examples" / "sample_log")
    candidates += [REPO / "target" / p / "examples" / "sample_log" for p in ("debug", "release")]
    for c in candidates:
        if c.exists():
            return c
    if shutil.which("cargo") is None:
        return None
    subprocess.run(
        ["cargo", "build", "-q", "-p", "pcm-log", "--example", "sample_log"],
        cwd=REPO,
        check=True,
    )
    built = REPO / "target" / "debug" / "examples" / "sample_log"
    return built if built.exists() else None
