"""Ctrl-C during a long pcm call raises KeyboardInterrupt within a second (issue 15).

The one place the Python tests start a Python child: a signal has to reach a process whose main
thread is inside the native call, and pytest's own process must not be the one interrupted."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

CHILD = textwrap.dedent(
    """
    import sys, time
    import pcm
    call = sys.argv[1]
    state = {"started": False}

    def progress(*_):
        if not state["started"]:
            state["started"] = True
            print("started", flush=True)

    try:
        if call == "meta_train":
            import tempfile
            pcm.meta_train(out=tempfile.mkdtemp(), iterations=100000, progress=progress)
        elif call == "adapt":
            pcm.adapt("random", "twin", pcm.PAPER_TASK_1, updates=100000, progress=progress)
        elif call == "train":
            # an epoch of this takes well under the grace period of 0.5 s
            ds = pcm.babble(samples=3000, seed=1)
            pcm.Surrogate.train(ds, epochs=100000, hidden=16, progress=progress)
        else:
            pcm.babble(samples=5_000_000, progress=progress)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(0)
    print("finished", flush=True)
    """
)


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child process is POSIX")
@pytest.mark.parametrize("call", ["meta_train", "adapt", "babble", "train"])
def test_ctrl_c_raises_keyboard_interrupt_within_a_second(call: str) -> None:
    p = subprocess.Popen(
        [sys.executable, "-c", CHILD, call],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert p.stdout is not None
        line = p.stdout.readline().strip()
        assert line == "started", (line, p.stderr.read() if p.stderr else "")
        time.sleep(0.3)  # well inside the call (the first report came from it)
        sent = time.perf_counter()
        p.send_signal(signal.SIGINT)
        line = p.stdout.readline().strip()
        elapsed = time.perf_counter() - sent
        assert line == "interrupted", (line, p.stderr.read() if p.stderr else "")
        assert elapsed < 1.0, f"KeyboardInterrupt came {elapsed:.2f} s after SIGINT"
        assert p.wait(timeout=10) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
