"""Ctrl-C during a long pcm call raises KeyboardInterrupt within a second (issue 15).

The one place the Python tests start a Python child: a signal has to reach a process whose main
thread is inside the native call, and pytest's own process must not be the one interrupted."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest

CHILD = textwrap.dedent(
    """
    import signal, sys, time
    import pcm
    # A process started in the background by a non-interactive shell (as CI may be) inherits
    # SIGINT ignored, and Python then installs no KeyboardInterrupt handler: restore it, as an
    # interactive session has it.
    signal.signal(signal.SIGINT, signal.default_int_handler)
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
    lines: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        assert p.stdout is not None
        for out in p.stdout:
            lines.put(out.strip())
        lines.put("<eof>")

    threading.Thread(target=pump, daemon=True).start()

    def next_line(timeout: float) -> str:
        try:
            return lines.get(timeout=timeout)
        except queue.Empty:
            return f"<nothing within {timeout} s>"

    try:
        line = next_line(120.0)
        assert line == "started", line
        time.sleep(0.3)  # well inside the call (the first report came from it)
        sent = time.perf_counter()
        p.send_signal(signal.SIGINT)
        line = next_line(30.0)
        elapsed = time.perf_counter() - sent
        assert line == "interrupted", line
        assert elapsed < 1.0, f"KeyboardInterrupt came {elapsed:.2f} s after SIGINT"
        assert p.wait(timeout=10) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
