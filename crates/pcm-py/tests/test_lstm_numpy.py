"""The surrogate's weight file is PyTorch's nn.LSTM, checked without torch.

An independent NumPy (float64) implementation of ``torch.nn.LSTM`` (gate order i, f, g, o) and
``torch.nn.Linear`` reads ``surrogate.safetensors`` with a hand-written reader (no safetensors
package) and ``surrogate.json`` for the normalisation, variant and target, builds the inputs from
the dataset CSV itself, and reproduces pcm's raw network outputs within 1e-5 (normalised units;
pcm computes in f32) and its predicted positions within 1e-5 x the output std (mm), against both
``pcm train-dynamics --eval --dump`` and ``pcm.Surrogate.predict``. The check is not vacuous: every
other order of the four gate blocks misses pcm by a wide margin. A file written the other way
round (random weights with a non-zero ``bias_hh_l0``, as torch would train them) loads into pcm
and gives the NumPy model's outputs too.
"""

from __future__ import annotations

import itertools
import json
import os
import pathlib
import struct
import subprocess

import numpy as np
import pytest

import pcm

REPO = pathlib.Path(__file__).resolve().parents[3]
N_DUMP = 64  # windows in pcm's dump (the first ones; babbling holds set-points, so not fewer)
OUT_ATOL = 1e-5  # normalised output units (pcm's f32 against float64)
INPUT_ATOL = 1e-6  # normalised inputs: f32 rounding of values of order 1
NAMES = {"weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0", "fc.weight", "fc.bias"}


def pcm_bin() -> str:
    env = os.environ.get("PCM_BIN")
    if env:
        return env
    for p in (REPO / "target/release/pcm", REPO / "target/debug/pcm"):
        if p.exists():
            return str(p)
    pytest.fail("pcm binary not found: build it or set PCM_BIN")


def run(*args: object) -> str:
    r = subprocess.run([pcm_bin(), *map(str, args)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"pcm {' '.join(map(str, args))} failed:\n{r.stderr}"
    return r.stdout


# --- safetensors without the safetensors package -----------------------------------------------


def read_safetensors(path: pathlib.Path) -> tuple[dict[str, np.ndarray], dict, int]:
    """u64 LE header length N, N bytes of JSON header, then the raw little-endian tensor bytes."""
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    data = raw[8 + n :]
    meta = header.pop("__metadata__", {})
    out = {}
    for name, info in header.items():
        assert info["dtype"] == "F32", (name, info["dtype"])
        lo, hi = info["data_offsets"]
        assert hi - lo == 4 * int(np.prod(info["shape"])), (name, info)
        arr = np.frombuffer(data[lo:hi], dtype="<f4").reshape(info["shape"])
        out[name] = arr.astype(np.float64)
    # The byte ranges tile the data block exactly (no gaps, no overlaps, nothing after).
    spans = sorted(tuple(v["data_offsets"]) for v in header.values())
    assert spans[0][0] == 0 and spans[-1][1] == len(data)
    assert all(a[1] == b[0] for a, b in zip(spans, spans[1:])), spans
    return out, meta, n


def write_safetensors(path: pathlib.Path, tensors: dict[str, np.ndarray], meta: dict) -> None:
    header: dict = {"__metadata__": meta}
    blobs, off = [], 0
    for name, arr in tensors.items():
        b = np.ascontiguousarray(arr, dtype="<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(arr.shape),
                        "data_offsets": [off, off + len(b)]}
        blobs.append(b)
        off += len(b)
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)  # pad the header to a multiple of 8 bytes, as the format asks
    path.write_bytes(struct.pack("<Q", len(h)) + h + b"".join(blobs))


# --- nn.LSTM + nn.Linear in NumPy ---------------------------------------------------------------


def sigmoid(v: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-v))


def lstm_forward(w: dict[str, np.ndarray], x: np.ndarray, order: str = "ifgo") -> np.ndarray:
    """fc(nn.LSTM(x)[0][:, -1]) for x of shape [B, T, I], h_0 = c_0 = 0.

    `order` names what the file's four H-row blocks are taken to be: "ifgo" is PyTorch's order;
    any other is a deliberately wrong reading, for the negative check.
    """
    h_size = w["weight_hh_l0"].shape[1]
    blocks = {g: slice(k * h_size, (k + 1) * h_size) for k, g in enumerate(order)}
    b, steps, _ = x.shape
    h = np.zeros((b, h_size))
    c = np.zeros((b, h_size))
    for t in range(steps):
        gates = (x[:, t] @ w["weight_ih_l0"].T + w["bias_ih_l0"]
                 + h @ w["weight_hh_l0"].T + w["bias_hh_l0"])
        i = sigmoid(gates[:, blocks["i"]])
        f = sigmoid(gates[:, blocks["f"]])
        g = np.tanh(gates[:, blocks["g"]])
        o = sigmoid(gates[:, blocks["o"]])
        c = f * c + i * g
        h = o * np.tanh(c)
    return h @ w["fc.weight"].T + w["fc.bias"]


# --- inputs and outputs as the metadata defines them --------------------------------------------


def windows_from_csv(rows: np.ndarray, meta: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised inputs [N, 4, I] of every window, with the raw u [N, 4, 6] and x [N, 4, 3].

    Row k = (t, u11..u23, x, y, z); window w holds rows w..w+3 and predicts row w+4's position.
    """
    win = meta["architecture"]["window"]
    n = len(rows) - win
    u = np.stack([rows[w : w + win, 1:7] for w in range(n)])
    x = np.stack([rows[w : w + win, 7:10] for w in range(n)])
    names = ["u11", "u12", "u13", "u21", "u22", "u23"]
    if meta["variant"] == "narx":
        names, feats = names + ["x", "y", "z"], np.concatenate([u, x], axis=2)
    else:
        assert meta["variant"] == "pressures", meta["variant"]
        feats = u
    assert meta["inputs"] == names  # the channel order the metadata declares
    norm = meta["normalisation"]
    z = (feats - np.array(norm["input_mean"])) / np.array(norm["input_std"])
    return z, u, x


def f32_values(v: list) -> np.ndarray:
    """pcm's dumped f32 values: JSON holds the shortest decimal of each f32, so round to f32."""
    return np.array(v, dtype=np.float32).astype(np.float64)


def to_positions(out: np.ndarray, meta: dict, x_now: np.ndarray) -> np.ndarray:
    norm = meta["normalisation"]
    v = out * np.array(norm["output_std"]) + np.array(norm["output_mean"])
    if meta["target"] == "delta":
        return x_now + v
    assert meta["target"] == "absolute", meta["target"]
    return v


def pos_atol(meta: dict) -> np.ndarray:
    """A raw-output error e maps to e x output_std mm per axis; 1e-9 mm for the f64 sums."""
    return OUT_ATOL * np.array(meta["normalisation"]["output_std"]) + 1e-9


def assert_positions_close(a: np.ndarray, b: np.ndarray, meta: dict) -> None:
    err = np.abs(a - b).max(axis=0)
    assert np.all(err < pos_atol(meta)), f"max error per axis {err} mm > {pos_atol(meta)} mm"


# --- fixtures ---------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=["narx", "pressures"])
def trained(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> dict:
    variant = request.param
    d = tmp_path_factory.mktemp(f"lstm_numpy_{variant}")
    data = d / "b.csv"
    run("babble", "--out", data, "--samples", 600, "--seed", 1)
    cfg = d / "train.toml"
    cfg.write_text("[train]\nhidden = 24\nbatch_size = 16\n")
    model_dir = d / "model"
    run("train-dynamics", "--data", data, "--out", model_dir, "--variant", variant,
        "--epochs", 1, "--threads", 1, "--config", cfg)
    dump_path = d / "d.json"
    run("train-dynamics", "--data", data, "--eval", model_dir, "--dump", dump_path,
        "--dump-windows", N_DUMP)
    rows = np.loadtxt(data, delimiter=",", skiprows=1)
    return {
        "dir": d,
        "data": data,
        "model": model_dir,
        "rows": rows,
        "meta": json.loads((model_dir / "surrogate.json").read_text()),
        "dump": json.loads(dump_path.read_text()),
        "variant": variant,
    }


# --- tests -------------------------------------------------------------------------------------


def test_weight_file_is_a_plain_torch_state_dict(trained: dict) -> None:
    meta = trained["meta"]
    arch = meta["architecture"]
    w, st_meta, header_len = read_safetensors(trained["model"] / "surrogate.safetensors")
    assert set(w) == NAMES
    assert header_len % 8 == 0
    # __metadata__ is str -> str (the format's rule); pcm tags its files.
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in st_meta.items()), st_meta
    assert st_meta.get("pcm_format") == meta["format"] == "pcm-lstm-surrogate"
    assert meta["variant"] == trained["variant"]
    assert meta["target"] == ("delta" if trained["variant"] == "narx" else "absolute")
    assert arch["gate_order"] == "ifgo" and arch["num_layers"] == 1 and arch["dtype"] == "F32"
    i_size, h_size, o_size = arch["input_size"], arch["hidden_size"], arch["output_size"]
    assert (i_size, h_size, o_size) == (9 if trained["variant"] == "narx" else 6, 24, 3)
    want = {"weight_ih_l0": [4 * h_size, i_size], "weight_hh_l0": [4 * h_size, h_size],
            "bias_ih_l0": [4 * h_size], "bias_hh_l0": [4 * h_size],
            "fc.weight": [o_size, h_size], "fc.bias": [o_size]}
    assert {k: list(v.shape) for k, v in w.items()} == want
    assert arch["tensors"] == want
    assert all(np.all(np.isfinite(v)) for v in w.values())


def test_numpy_lstm_reproduces_pcm(trained: dict) -> None:
    meta, dump, rows = trained["meta"], trained["dump"], trained["rows"]
    w, _, _ = read_safetensors(trained["model"] / "surrogate.safetensors")
    win = meta["architecture"]["window"]
    assert dump["window"] == win == 4 and dump["input_size"] == meta["architecture"]["input_size"]

    # The input layout, built independently from the CSV, is what pcm fed its network.
    z, u, x = windows_from_csv(rows, meta)
    pcm_in = f32_values(dump["inputs"])
    assert pcm_in.shape == (N_DUMP, win, meta["architecture"]["input_size"])
    assert len({a.tobytes() for a in pcm_in}) >= 8  # enough distinct windows to mean something
    np.testing.assert_allclose(z[:N_DUMP], pcm_in, atol=INPUT_ATOL, rtol=0)

    # Raw outputs: NumPy on pcm's own (f32) inputs and on the CSV-built (f64) inputs.
    pcm_out = f32_values(dump["outputs"])
    np.testing.assert_allclose(lstm_forward(w, pcm_in), pcm_out, atol=OUT_ATOL, rtol=0)
    y = lstm_forward(w, z)
    np.testing.assert_allclose(y[:N_DUMP], pcm_out, atol=OUT_ATOL, rtol=0)
    assert np.abs(pcm_out).max() > 1e-2  # a network that outputs ~0 would prove nothing

    # Predicted positions (mm): de-normalised as the metadata says, from x_k = row w+3.
    pcm_pos = np.array(dump["positions"], dtype=np.float64)
    x_now = x[:, -1]
    np.testing.assert_allclose(to_positions(pcm_out, meta, x_now[:N_DUMP]), pcm_pos,
                               atol=1e-9, rtol=0)  # the de-normalisation alone
    pos = to_positions(y, meta, x_now)
    assert_positions_close(pos[:N_DUMP], pcm_pos, meta)

    # pcm.Surrogate.predict on every window of the dataset, from raw kPa and mm.
    pred = pcm.Surrogate.load(trained["model"]).predict(u, x)
    assert pred.shape == (len(rows) - win, 3)
    np.testing.assert_allclose(pred[:N_DUMP], pcm_pos, atol=1e-9, rtol=0)
    assert_positions_close(pos, pred, meta)


def test_a_wrong_gate_order_is_caught(trained: dict) -> None:
    """Reading the blocks in any order but i, f, g, o misses pcm by far more than OUT_ATOL.

    After one epoch the smallest such error over the dumped windows is ~3e-2 (measured), so
    100 x OUT_ATOL leaves margin both ways; the right order is within ~1e-7."""
    w, _, _ = read_safetensors(trained["model"] / "surrogate.safetensors")
    pcm_in = f32_values(trained["dump"]["inputs"])
    pcm_out = f32_values(trained["dump"]["outputs"])
    assert np.abs(lstm_forward(w, pcm_in, "ifgo") - pcm_out).max() < OUT_ATOL
    errors = {}
    for perm in itertools.permutations("ifgo"):
        order = "".join(perm)
        if order != "ifgo":
            errors[order] = np.abs(lstm_forward(w, pcm_in, order) - pcm_out).max()
    assert len(errors) == 23
    assert min(errors.values()) > 100 * OUT_ATOL, errors
    assert errors["figo"] > 100 * OUT_ATOL  # i and f swapped, the likeliest mix-up


def test_torch_style_weights_load_into_pcm(trained: dict) -> None:
    """A state dict pcm did not train (random weights, non-zero bias_hh_l0, as torch has) loads
    into pcm and gives the NumPy model's outputs: both biases are added, the layout is torch's."""
    meta = trained["meta"]
    arch = meta["architecture"]
    i_size, h_size = arch["input_size"], arch["hidden_size"]
    rng = np.random.default_rng(7)
    k = 1.0 / np.sqrt(h_size)  # torch's default init range
    w = {
        "weight_ih_l0": rng.uniform(-k, k, (4 * h_size, i_size)),
        "weight_hh_l0": rng.uniform(-k, k, (4 * h_size, h_size)),
        "bias_ih_l0": rng.uniform(-k, k, 4 * h_size),
        "bias_hh_l0": rng.uniform(-k, k, 4 * h_size),
        "fc.weight": rng.uniform(-k, k, (3, h_size)),
        "fc.bias": rng.uniform(-k, k, 3),
    }
    w = {name: v.astype("<f4").astype(np.float64) for name, v in w.items()}  # what the file holds
    model2 = trained["dir"] / "model_torch_style"
    model2.mkdir(exist_ok=True)
    (model2 / "surrogate.json").write_text((trained["model"] / "surrogate.json").read_text())
    write_safetensors(model2 / "surrogate.safetensors", w, {"format": "pt"})
    back, _, _ = read_safetensors(model2 / "surrogate.safetensors")
    assert all(np.array_equal(back[n], w[n]) for n in NAMES)

    dump_path = trained["dir"] / "d_torch_style.json"
    run("train-dynamics", "--data", trained["data"], "--eval", model2, "--dump", dump_path,
        "--dump-windows", N_DUMP)
    dump = json.loads(dump_path.read_text())
    pcm_in = f32_values(dump["inputs"])
    pcm_out = f32_values(dump["outputs"])
    np.testing.assert_allclose(lstm_forward(w, pcm_in), pcm_out, atol=OUT_ATOL, rtol=0)
    # Without bias_hh_l0 the NumPy model would not match: the test sees that bias.
    no_hh = dict(w, bias_hh_l0=np.zeros(4 * h_size))
    assert np.abs(lstm_forward(no_hh, pcm_in) - pcm_out).max() > 100 * OUT_ATOL
    assert np.abs(lstm_forward(w, pcm_in, "figo") - pcm_out).max() > 100 * OUT_ATOL

    z, u, x = windows_from_csv(trained["rows"], meta)
    pos = to_positions(lstm_forward(w, z), meta, x[:, -1])
    pred = pcm.Surrogate.load(model2).predict(u, x)
    assert_positions_close(pos, pred, meta)
