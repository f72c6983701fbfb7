"""`pcm run-hw` against an independent Modbus stack: a pymodbus RTU server on a socat pty pair.

pcm's own end-to-end tests (tests/run_hw.rs) drive the driver against `pcm run-hw emulate`, whose
RTU codec is pcm's own; here the I/O module is a pymodbus 3.9 server (its framer, its CRC, its
datastore), so a mistake shared by pcm's client and pcm's emulator cannot hide.

The module (slave 7, non-default register addresses, so every value pcm uses must come from the
config): six set-point holding registers, mirrored into six input registers that pcm reads back
as measured pressures; the communication watchdog's timeout register and six fault-state
registers, with the watchdog itself (silence for the timeout copies the fault-state values into
the set-points); exception 0x02 for any other address. A Python thread streams tracker datagrams
(JSON and CSV, alternately) to pcm over loopback UDP.

The test runs `pcm run-hw check` (reads only; then twice more, against a register outside the
map, which pymodbus answers with exception 0x02, and a slave id nobody answers to), `pcm run-hw
vent`, one `pcm run-hw control` episode with an untrained policy, checks what the module received
(watchdog registers with the config's values, every set-point frame inside the limits and the
slew bound, each run ending in the safe state), then stops the server in the middle of a second
control run and checks that pcm faults on the dead link with a message naming it and a non-zero
exit, that its log does not claim a verified vent, and that the module, left with pcm's last
in-limit command, vents itself through the watchdog pcm configured.

Needs socat and pymodbus>=3.9,<3.10 (with pyserial): skipped when they are missing, except when
the environment variable CI is set, where that is a failure. Needs the pcm binary (PCM_BIN or
target/{release,debug}/pcm), not the pcm Python package.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import math
import os
import re
import select
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
EXAMPLE_CONFIG = REPO / "config" / "hw-example.toml"

# The module and the config written for it (everything else as in config/hw-example.toml).
SLAVE = 7
SETPOINT_START = 0
SENSOR_START = 0
TIMEOUT_REGISTER = 300
SAFE_VALUE_REGISTER = 320
WATCHDOG_TIMEOUT_MS = 250
COUNTS_PER_KPA = 10_000 / 600.0  # the example's scaling: 0..10000 counts for 0..600 kPa
# Tight enough that the untrained policy's steps hit both (see the control episode below).
MAX_KPA = 50.0
SLEW_KPA = 8.0
SAFE_KPA = [0.0, 6.0, 12.0, 18.0, 24.0, 30.0]
SAFE_COUNTS = [round(p * COUNTS_PER_KPA) for p in SAFE_KPA]  # 0, 100, ..., 500
# What the module holds at power-up, so `check` has something other than zeros to read back.
POWER_UP_SETPOINTS = [600, 1200, 1800, 2400, 3000, 3600]
TRACKER_POS_MM = (12.5, 80.0, 745.0)
PERIOD_MS = 50.0

N = 6
ILLEGAL_DATA_ADDRESS = 0x02
CMD_TIMEOUT_S = 60.0


def _require(cond: bool, reason: str) -> None:
    """Skip without the tools, unless CI is set: then their absence fails the test."""
    if cond:
        return
    if os.environ.get("CI"):
        pytest.fail(f"{reason} (CI is set, so this test must run)")
    pytest.skip(reason)


def _pymodbus():
    try:
        import pymodbus
        import serial  # noqa: F401  (pyserial: pymodbus's serial transport)
        from pymodbus.datastore import (
            ModbusSequentialDataBlock,
            ModbusServerContext,
            ModbusSlaveContext,
        )
        from pymodbus.framer import FramerType
        from pymodbus.server import ModbusSerialServer
    except ImportError as e:
        _require(False, f"pymodbus>=3.9,<3.10 with pyserial is not installed ({e})")
        raise
    version = tuple(int(p) for p in re.findall(r"\d+", pymodbus.__version__)[:2])
    _require(
        version == (3, 9),
        f"pymodbus {pymodbus.__version__} installed; this test needs pymodbus>=3.9,<3.10",
    )
    return {
        "block": ModbusSequentialDataBlock,
        "server_context": ModbusServerContext,
        "slave_context": ModbusSlaveContext,
        "framer": FramerType.RTU,
        "server": ModbusSerialServer,
    }


def pcm_bin() -> str:
    env = os.environ.get("PCM_BIN")
    if env:
        return env
    for profile in ("release", "debug"):
        p = REPO / "target" / profile / "pcm"
        if p.exists():
            return str(p)
    pytest.fail("pcm binary not found: build it (cargo build --bin pcm) or set PCM_BIN")


# --------------------------------------------------------------------------------------------
# The hardware config: config/hw-example.toml with a few keys changed.
# --------------------------------------------------------------------------------------------


def _set_key(text: str, section: str, key: str, value: str) -> str:
    """Replace `key = ...` (keeping its comment) in `[section]` of the example."""
    header = re.search(rf"^\[{re.escape(section)}\][^\n]*\n", text, re.MULTILINE)
    assert header, f"[{section}] not in {EXAMPLE_CONFIG}"
    nxt = re.search(r"^\[", text[header.end() :], re.MULTILINE)
    end = header.end() + (nxt.start() if nxt else len(text) - header.end())
    body = text[header.end() : end]
    line = re.compile(rf"^({re.escape(key)}\s*=\s*)(.*?)(\s*(#.*)?)$", re.MULTILINE)
    new_body, n = line.subn(lambda m: m.group(1) + value + m.group(3), body, count=1)
    assert n == 1, f"{section}.{key} not in {EXAMPLE_CONFIG}"
    return text[: header.end()] + new_body + text[end:]


def toml_list(v) -> str:
    return "[" + ", ".join(str(x) for x in v) + "]"


def write_config(path: Path, port: str, tracker_port: int, extra=()) -> Path:
    """The example with the changes below, then `extra` ((section, key, value), ...)."""
    text = EXAMPLE_CONFIG.read_text()
    changes = [
        # pyserial cannot set parity on a pty; no parity wants two stop bits.
        ("serial", "port", json.dumps(port)),
        ("serial", "parity", '"none"'),
        ("serial", "stop_bits", "2"),
        # A debug pcm and a Python server on a loaded CI machine: generous timeouts.
        ("bus", "request_timeout_ms", "100"),
        ("bus", "retries", "2"),
        ("setpoints", "slave", str(SLAVE)),
        ("setpoints", "start_register", str(SETPOINT_START)),
        ("sensors", "slave", str(SLAVE)),
        ("sensors", "start_register", str(SENSOR_START)),
        ("limits", "max_kpa", toml_list([MAX_KPA] * N)),
        ("limits", "slew_kpa_per_cycle", str(SLEW_KPA)),
        ("limits", "safe_kpa", toml_list(SAFE_KPA)),
        # Room for a descheduled debug process between arming and its first command (as in
        # tests/run_hw.rs); the deadline's timing is the fault matrix's job.
        ("watchdog", "command_deadline_periods", "10"),
        ("module_watchdog", "timeout_register", str(TIMEOUT_REGISTER)),
        ("module_watchdog", "timeout_ms", str(WATCHDOG_TIMEOUT_MS)),
        ("module_watchdog", "safe_value_register", str(SAFE_VALUE_REGISTER)),
        ("tracker", "bind", json.dumps(f"127.0.0.1:{tracker_port}")),
        ("control", "period_ms", str(PERIOD_MS)),
        ("control", "settle_periods", "2"),
        *extra,
    ]
    for section, key, value in changes:
        text = _set_key(text, section, key, value)
    path.write_text(text)
    return path


# --------------------------------------------------------------------------------------------
# The I/O module: register map, set-point mirror, communication watchdog, record of writes.
# --------------------------------------------------------------------------------------------


def _in_block(addr: int, count: int, start: int) -> bool:
    return start <= addr and addr + count <= start + N


class Module:
    """The module's registers (behind pymodbus's datastore) and its communication watchdog."""

    def __init__(self, pm):
        self.lock = threading.RLock()
        self.t0 = time.monotonic()
        self.writes: list[tuple[float, int, list[int]]] = []  # (t, address, values), all writes
        self.frames: list[tuple[float, list[int]]] = []  # set-points after each set-point write
        self.watchdog_trips: list[float] = []
        self.last_request: float | None = None
        module = self

        class Holding(pm["block"]):
            """Holding registers: a set-point write is mirrored into the input registers."""

            def getValues(self, address, count=1):
                with module.lock:
                    module.last_request = time.monotonic()
                    return super().getValues(address, count)

            def setValues(self, address, values):
                with module.lock:
                    module.last_request = time.monotonic()
                    super().setValues(address, values)
                    module._after_write(address - 1, list(values))

        class Inputs(pm["block"]):
            def getValues(self, address, count=1):
                with module.lock:
                    module.last_request = time.monotonic()
                    return super().getValues(address, count)

        class Context(pm["slave_context"]):
            """ModbusSlaveContext with the module's register map: other addresses get 0x02."""

            def getValues(self, fc_as_hex, address, count=1):
                if not module.readable(self.decode(fc_as_hex), address, count):
                    return ILLEGAL_DATA_ADDRESS
                return super().getValues(fc_as_hex, address, count)

            def setValues(self, fc_as_hex, address, values):
                if not module.writable(self.decode(fc_as_hex), address, len(values)):
                    return ILLEGAL_DATA_ADDRESS
                return super().setValues(fc_as_hex, address, values)

        # ModbusSlaveContext adds 1 to every wire address; a block starting at 1 undoes that.
        self.holding = Holding(1, [0] * 0x10000)
        self.inputs = Inputs(1, [0] * 0x10000)
        self.holding.values[SETPOINT_START : SETPOINT_START + N] = POWER_UP_SETPOINTS
        self.inputs.values[SENSOR_START : SENSOR_START + N] = POWER_UP_SETPOINTS
        empty = pm["block"](1, [0] * 16)
        self.context = pm["server_context"](
            slaves={SLAVE: Context(di=empty, co=empty, hr=self.holding, ir=self.inputs)},
            single=False,
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watchdog, name="module-watchdog", daemon=True)
        self._thread.start()

    @staticmethod
    def readable(kind: str, addr: int, count: int) -> bool:
        if kind == "i":
            return _in_block(addr, count, SENSOR_START)
        return kind == "h" and Module.writable(kind, addr, count)

    @staticmethod
    def writable(kind: str, addr: int, count: int) -> bool:
        return kind == "h" and (
            _in_block(addr, count, SETPOINT_START)
            or _in_block(addr, count, SAFE_VALUE_REGISTER)
            or (count == 1 and addr == TIMEOUT_REGISTER)
        )

    def _now(self) -> float:
        return time.monotonic() - self.t0

    def _after_write(self, addr: int, values: list[int]) -> None:
        self.writes.append((self._now(), addr, values))
        if addr < SETPOINT_START + N and addr + len(values) > SETPOINT_START:
            sp = self.setpoints()
            # The sensors read the set-points back (same scaling in the config: counts as they are).
            self.inputs.values[SENSOR_START : SENSOR_START + N] = sp
            self.frames.append((self._now(), sp))

    def setpoints(self) -> list[int]:
        with self.lock:
            return list(self.holding.values[SETPOINT_START : SETPOINT_START + N])

    def register(self, addr: int, count: int = 1) -> list[int]:
        with self.lock:
            return list(self.holding.values[addr : addr + count])

    def snapshot(self):
        with self.lock:
            return list(self.writes), list(self.frames), list(self.watchdog_trips)

    def _watchdog(self) -> None:
        """Silence for the timeout register's ms: copy the fault-state values to the outputs."""
        while not self._stop.wait(0.005):
            with self.lock:
                timeout_ms = self.holding.values[TIMEOUT_REGISTER]
                last = self.last_request
                if not timeout_ms or last is None:
                    continue
                if time.monotonic() - last < timeout_ms / 1e3:
                    continue
                safe = self.holding.values[SAFE_VALUE_REGISTER : SAFE_VALUE_REGISTER + N]
                if self.setpoints() != safe:
                    self.holding.values[SETPOINT_START : SETPOINT_START + N] = safe
                    self.inputs.values[SENSOR_START : SENSOR_START + N] = safe
                    self.watchdog_trips.append(self._now())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


class Server:
    """pymodbus's RTU server for `module` on `port`, in a thread with its own event loop."""

    def __init__(self, pm, module: Module, port: str):
        self.loop = asyncio.new_event_loop()
        self.server = None
        self.error: BaseException | None = None
        ready = threading.Event()

        async def serve():
            self.server = pm["server"](
                module.context,
                framer=pm["framer"],
                port=port,
                baudrate=115200,
                bytesize=8,
                parity="N",
                stopbits=2,
                ignore_missing_slaves=True,  # a multi-drop module ignores other slave ids
            )
            await self.server.serve_forever(background=True)
            if self.server.transport is None:
                raise RuntimeError(f"pymodbus could not open {port}")
            ready.set()
            await self.server.serving

        def run():
            asyncio.set_event_loop(self.loop)
            try:
                self.loop.run_until_complete(serve())
            except BaseException as e:  # reported by the test thread
                self.error = e
            finally:
                ready.set()

        self.thread = threading.Thread(target=run, name="pymodbus-server", daemon=True)
        self.thread.start()
        assert ready.wait(10), "the pymodbus server did not start in 10 s"
        assert self.error is None, f"the pymodbus server failed: {self.error!r}"

    def stop(self) -> None:
        if self.thread.is_alive() and self.server is not None:
            fut = asyncio.run_coroutine_threadsafe(self.server.shutdown(), self.loop)
            try:
                fut.result(timeout=5)
            except (
                RuntimeError,
                concurrent.futures.TimeoutError,
                concurrent.futures.CancelledError,
            ):
                pass  # the loop stopped on its own meanwhile; the join below decides
        self.thread.join(timeout=5)
        assert not self.thread.is_alive(), "the pymodbus server thread did not stop"
        if not self.loop.is_closed():
            self.loop.close()


# --------------------------------------------------------------------------------------------
# The tracker: one datagram every 10 ms, JSON and CSV alternately, to pcm over loopback.
# --------------------------------------------------------------------------------------------


class Tracker:
    def __init__(self, port: int, max_s: float = 300.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.target = ("127.0.0.1", port)
        self._stop = threading.Event()
        self.sent = 0

        def run():
            t0 = time.monotonic()
            while not self._stop.wait(0.01) and time.monotonic() - t0 < max_s:
                t = time.monotonic() - t0
                x, y, z = TRACKER_POS_MM
                if self.sent % 2:
                    msg = f"{t:.4f},{x},{y},{z},1"
                else:
                    msg = json.dumps({"t": round(t, 4), "x": x, "y": y, "z": z, "valid": True})
                try:
                    self.sock.sendto(msg.encode(), self.target)
                except OSError:  # pcm not listening yet: a camera does not care either
                    pass
                self.sent += 1

        self.thread = threading.Thread(target=run, name="tracker", daemon=True)
        self.thread.start()

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)
        self.sock.close()


# --------------------------------------------------------------------------------------------
# Processes.
# --------------------------------------------------------------------------------------------


def start_socat() -> tuple[subprocess.Popen, str, str]:
    """`socat -d -d pty,raw,echo=0 pty,raw,echo=0`; its two pty paths from stderr."""
    proc = subprocess.Popen(
        ["socat", "-d", "-d", "pty,raw,echo=0", "pty,raw,echo=0"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    names: list[str] = []
    seen = b""
    deadline = time.monotonic() + 10
    while len(names) < 2 and time.monotonic() < deadline:
        r, _, _ = select.select([proc.stderr], [], [], 0.1)
        if not r:
            if proc.poll() is not None:
                break
            continue
        chunk = os.read(proc.stderr.fileno(), 4096)
        if not chunk:
            break
        seen += chunk
        names = re.findall(rb"PTY is (\S+)", seen)
    if len(names) < 2:
        proc.kill()
        proc.wait(timeout=5)
        raise AssertionError(f"socat printed no pty pair: {seen!r}")
    # socat keeps logging (-d -d) to stderr; drain it so it never blocks on a full pipe.
    threading.Thread(target=lambda: proc.stderr.read(), daemon=True).start()
    return proc, names[0].decode(), names[1].decode()


def stop_process(proc: subprocess.Popen | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.kill()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pass


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Rig:
    """socat, the module and its pymodbus server, the tracker, and the pcm processes."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        self.socat = self.module = self.server = self.tracker = None

    def start(self, pm) -> None:
        self.socat, module_port, pcm_port = start_socat()
        self.module = Module(pm)
        self.server = Server(pm, self.module, module_port)
        tracker_port = free_udp_port()
        self.tracker = Tracker(tracker_port)
        self.config = write_config(self.tmp / "hw.toml", pcm_port, tracker_port)
        self.pcm_port, self.tracker_port = pcm_port, tracker_port

    def variant(self, name: str, *changes) -> Path:
        """The test's config with `changes` ((section, key, value), ...)."""
        return write_config(self.tmp / name, self.pcm_port, self.tracker_port, changes)

    def pcm(self, *args: str) -> subprocess.Popen:
        proc = subprocess.Popen(
            [pcm_bin(), *args],
            cwd=self.tmp,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.procs.append(proc)
        return proc

    def run_hw(self, *args: str, config: Path | None = None) -> tuple[int, str, str]:
        proc = self.pcm("run-hw", *args, "--config", str(config or self.config))
        try:
            out, err = proc.communicate(timeout=CMD_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            stop_process(proc)
            out, err = proc.communicate(timeout=10)
            raise AssertionError(f"pcm run-hw {' '.join(args)} ran over {CMD_TIMEOUT_S} s:\n{err}")
        return proc.returncode, out, err

    def close(self) -> None:
        """Stop everything (each step even when an earlier one failed), then report a failure."""
        errors = []
        for step in (
            *(lambda p=p: stop_process(p) for p in self.procs),
            self.server and self.server.stop,
            self.tracker and self.tracker.close,
            self.module and self.module.close,
            lambda: stop_process(self.socat),
        ):
            try:
                if step:
                    step()
            except Exception as e:  # noqa: BLE001  (the others must still run)
                errors.append(e)
        if errors:
            raise errors[0]


@pytest.fixture
def rig(tmp_path):
    _require(shutil.which("socat") is not None, "socat is not installed")
    pm = _pymodbus()
    r = Rig(tmp_path)
    try:
        r.start(pm)
        yield r
    finally:
        r.close()


# --------------------------------------------------------------------------------------------
# Checks on what the module received.
# --------------------------------------------------------------------------------------------


def check_frames(frames: list[tuple[float, list[int]]], start_prev: list[int]) -> None:
    """Every set-point frame inside [min, max]; no step beyond the slew bound (safe frames,
    which the supervisor may send at any time, excepted)."""
    prev = start_prev
    for t, f in frames:
        if f != SAFE_COUNTS:
            for i in range(N):
                kpa = f[i] / COUNTS_PER_KPA
                step = abs(f[i] - prev[i]) / COUNTS_PER_KPA
                assert 0.0 <= kpa <= MAX_KPA + 1e-9, f"t={t:.3f}: channel {i} at {kpa} kPa"
                assert step <= SLEW_KPA + 1e-9, f"t={t:.3f}: channel {i} stepped {step} kPa"
        prev = f


def check_configured(writes, since: int) -> None:
    """pcm's start-up: fault-state values and watchdog timeout from the config, then the safe
    set-points, in that order."""
    w = [(a, v) for _, a, v in writes[since:]]
    assert len(w) >= 3, w
    assert w[0] == (SAFE_VALUE_REGISTER, SAFE_COUNTS), w[:3]
    assert w[1] == (TIMEOUT_REGISTER, [WATCHDOG_TIMEOUT_MS]), w[:3]
    assert w[2] == (SETPOINT_START, SAFE_COUNTS), w[:3]


def wait_for(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_run_hw_against_a_pymodbus_module(rig):
    m = rig.module

    # check: reads the module's power-up set-points, their mirrored sensors and the tracker;
    # writes nothing.
    rc, out, err = rig.run_hw("check", "--json", "--log", "check.mcap")
    assert rc == 0, err
    v = json.loads(out)
    assert v["setpoint_registers"] == POWER_UP_SETPOINTS, v
    for got, want in zip(v["pressures_kpa"], POWER_UP_SETPOINTS):
        assert math.isclose(got, want / COUNTS_PER_KPA, abs_tol=1e-9), v
    assert v["position_mm"] == pytest.approx(list(TRACKER_POS_MM)), v
    writes, frames, _ = m.snapshot()
    assert writes == [], f"check wrote to the module: {writes}"

    # pymodbus's exception reply to a register outside the map, as pcm decodes it; and silence
    # from a slave id nobody answers to (the module ignores other ids, as on a multi-drop line).
    bad = rig.variant("bad-sensors.toml", ("sensors", "start_register", "100"))
    rc, out, err = rig.run_hw("check", "--log", "bad1.mcap", config=bad)
    assert rc != 0, out
    assert f"slave {SLAVE} rejected function 0x04: illegal data address (0x02)" in err, err
    other = rig.variant("other-slave.toml", ("setpoints", "slave", "9"), ("sensors", "slave", "9"))
    rc, out, err = rig.run_hw("check", "--log", "bad2.mcap", config=other)
    assert rc != 0, out
    assert "no valid reply from slave 9 to function 0x03 after 3 attempt(s)" in err, err
    assert m.snapshot()[0] == [], "a failed check wrote to the module"

    # vent: the module watchdog gets the config's timeout and fault-state values (the encoded
    # safe_kpa, in channel order), then the set-points go to the safe state.
    rc, out, err = rig.run_hw("vent", "--json", "--log", "vent.mcap")
    assert rc == 0, err
    v = json.loads(out)
    assert v["vented"] is True, v
    assert any(f"module watchdog {WATCHDOG_TIMEOUT_MS} ms" in e for e in v["events"]), v
    writes, frames, _ = m.snapshot()
    check_configured(writes, 0)
    assert m.register(TIMEOUT_REGISTER) == [WATCHDOG_TIMEOUT_MS]
    assert m.register(SAFE_VALUE_REGISTER, N) == SAFE_COUNTS
    assert m.setpoints() == SAFE_COUNTS
    assert all(f == SAFE_COUNTS for _, f in frames), frames

    # An untrained policy, as `pcm meta-train` writes policies. It observes the tracker's
    # position too: with the pressures alone it would see zeros from rest, and with zero biases
    # command zeros for ever.
    mt = 'hidden = [8]\nseed = 3\n[env]\nobs_mode = "pressures_position"\n'
    (rig.tmp / "mt.toml").write_text(mt)
    r = subprocess.run(
        [pcm_bin(), "meta-train", "--iterations", "0", "--out", "policy", "--quiet"]
        + ["--config", "mt.toml"],
        cwd=rig.tmp,
        capture_output=True,
        text=True,
        timeout=CMD_TIMEOUT_S,
    )
    assert r.returncode == 0, r.stderr
    assert (rig.tmp / "policy" / "policy.safetensors").exists()

    # One control episode: configured again, every frame inside the limits, ends safe.
    n_writes, n_frames = len(writes), len(frames)
    rc, out, err = rig.run_hw(
        "control", "--policy", "policy", "--target", "0,80,740", "--json", "--log", "c1.mcap"
    )
    assert rc == 0, err
    v = json.loads(out)
    assert v["stopped"] is None, v
    assert len(v["episodes"]) == 1 and math.isfinite(v["episodes"][0]["final_distance_mm"]), v
    writes, frames, _ = m.snapshot()
    check_configured(writes, n_writes)
    episode = frames[n_frames:]
    # configure's vent + 2 settle periods + 10 steps + disarm's vent
    assert len(episode) >= 14, episode
    check_frames(episode, SAFE_COUNTS)
    # The limits were exercised, not just respected: the policy's ramp reached max_kpa.
    top = round(MAX_KPA * COUNTS_PER_KPA)
    assert any(top in f for _, f in episode), f"no channel reached max_kpa: {episode}"
    assert episode[-1][1] == SAFE_COUNTS, episode[-1]
    assert m.setpoints() == SAFE_COUNTS

    # The module dies in the middle of a run: pcm must fault on the dead link, say so, and exit
    # non-zero; the module, left with pcm's last command, must vent itself by the watchdog pcm
    # configured.
    n_writes, n_frames = len(writes), len(frames)
    proc = rig.pcm(
        *("run-hw", "control", "--config", str(rig.config), "--policy", "policy"),
        *("--target", "0,80,740", "--episodes", "1000", "--json", "--log", "c2.mcap"),
    )
    wait_for(
        lambda: len(m.snapshot()[1]) >= n_frames + 20 or proc.poll() is not None,
        30,
        "20 set-point frames of the second control run",
    )
    assert proc.poll() is None, f"control stopped early:\n{proc.communicate(timeout=10)[1]}"
    rig.server.stop()
    stopped_at = time.monotonic()
    writes, frames, _ = m.snapshot()
    check_configured(writes, n_writes)
    run = frames[n_frames:]
    check_frames(run, SAFE_COUNTS)
    last = run[-1][1]
    assert last != SAFE_COUNTS, "pcm had vented before the server stopped"
    try:
        out, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        stop_process(proc)
        raise AssertionError("pcm did not stop within 30 s of the module going silent")
    fault_s = time.monotonic() - stopped_at
    assert proc.returncode != 0, f"pcm exited 0 after the module went silent:\n{out}\n{err}"
    # The fault names the link and the transaction: silence (socat keeps the line) or, should
    # socat drop the pty pair when the server closes its end, the port itself.
    assert re.search(r"link: (set-point write|pressure read): ", err), err
    assert f"no valid reply from slave {SLAVE}" in err or "serial port error" in err, err
    assert fault_s < 15, f"pcm took {fault_s:.1f} s to give up"
    # Nothing reached the module after the stop.
    assert m.snapshot()[1] == frames
    # The module's own watchdog vents it, with the values pcm wrote there.
    wait_for(
        lambda: m.setpoints() == SAFE_COUNTS,
        WATCHDOG_TIMEOUT_MS / 1e3 + 5,
        "the module watchdog to restore the safe set-points",
    )
    assert m.snapshot()[2], "the module watchdog never fired"
    # pcm's log says so too: the fault, then a vent it could not verify, not a verified one.
    r = subprocess.run(
        [pcm_bin(), "inspect", "c2.mcap", "--topic", "/pcm/safety"],
        cwd=rig.tmp,
        capture_output=True,
        text=True,
        timeout=CMD_TIMEOUT_S,
    )
    assert r.returncode == 0, r.stderr
    safety = [json.loads(line)["message"] for line in r.stdout.splitlines() if line.strip()]
    faults = [i for i, s in enumerate(safety) if s["kind"] == "fault"]
    assert faults and safety[faults[0]]["reason"].startswith("link: "), safety
    after = [s["reason"] for s in safety[faults[0] + 1 :]]
    wd = f"relying on the module watchdog ({WATCHDOG_TIMEOUT_MS} ms)"
    assert any("NOT verified" in a and wd in a for a in after), safety
    assert not any("verified by read-back" in a for a in after), safety
