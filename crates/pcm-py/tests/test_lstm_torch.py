"""The LSTM surrogate's weights load unchanged into torch.nn.LSTM + torch.nn.Linear.

pcm trains a small surrogate with `pcm train-dynamics`, dumps a few windows (normalised inputs,
raw network outputs, predicted positions) with `--eval DIR --dump FILE`, and this test rebuilds
the network in PyTorch from `surrogate.safetensors` + `surrogate.json` and reproduces pcm's
outputs within 1e-5. Skipped only when torch is not installed.
"""

import json
import os
import pathlib
import struct
import subprocess

import numpy as np
import pytest

torch = pytest.importorskip("torch")

REPO = pathlib.Path(__file__).resolve().parents[3]


def pcm_bin():
    env = os.environ.get("PCM_BIN")
    if env:
        return env
    for p in (REPO / "target/release/pcm", REPO / "target/debug/pcm"):
        if p.exists():
            return str(p)
    pytest.fail("pcm binary not found: build it or set PCM_BIN")


def run(*args):
    r = subprocess.run([pcm_bin(), *map(str, args)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"pcm {' '.join(map(str, args))} failed:\n{r.stderr}"
    return r.stdout


def read_safetensors(path):
    """Minimal safetensors reader (8-byte header length, JSON header, little-endian data)."""
    raw = pathlib.Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    data = raw[8 + n :]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        assert info["dtype"] == "F32", (name, info["dtype"])
        lo, hi = info["data_offsets"]
        out[name] = torch.from_numpy(
            np.frombuffer(data[lo:hi], dtype="<f4").reshape(info["shape"]).copy()
        )
    return out


def load_torch_model(model_dir):
    meta = json.loads((model_dir / "surrogate.json").read_text())
    arch = meta["architecture"]
    sd = read_safetensors(model_dir / "surrogate.safetensors")
    lstm = torch.nn.LSTM(arch["input_size"], arch["hidden_size"], batch_first=True)
    fc = torch.nn.Linear(arch["hidden_size"], arch["output_size"])
    lstm.load_state_dict({k: v for k, v in sd.items() if not k.startswith("fc.")})
    fc.load_state_dict({"weight": sd["fc.weight"], "bias": sd["fc.bias"]})
    return meta, lstm, fc


@pytest.mark.parametrize("variant", ["narx", "pressures"])
def test_torch_reproduces_pcm_predictions(tmp_path, variant):
    data = tmp_path / "babble.csv"
    run("babble", "--out", data, "--samples", 400, "--seed", 3)
    cfg = tmp_path / "train.toml"
    cfg.write_text("[train]\nhidden = 24\nbatch_size = 16\n")
    model_dir = tmp_path / "model"
    run("train-dynamics", "--data", data, "--out", model_dir, "--variant", variant,
        "--epochs", 2, "--threads", 1, "--config", cfg)
    dump_path = tmp_path / "dump.json"
    run("train-dynamics", "--eval", model_dir, "--data", data, "--dump", dump_path,
        "--dump-windows", 12)
    dump = json.loads(dump_path.read_text())
    meta, lstm, fc = load_torch_model(model_dir)
    assert meta["variant"] == variant
    assert meta["architecture"]["gate_order"] == "ifgo"

    x = torch.tensor(dump["inputs"], dtype=torch.float32)  # [N, 4, I]
    assert x.shape == (12, 4, meta["architecture"]["input_size"])
    with torch.no_grad():
        y = fc(lstm(x)[0][:, -1]).numpy()
    pcm_out = np.array(dump["outputs"], dtype=np.float64)
    np.testing.assert_allclose(y, pcm_out, atol=1e-5, rtol=0)

    # The inputs are the CSV rows normalised as the metadata says (window w = rows w..w+3).
    rows = np.loadtxt(data, delimiter=",", skiprows=1)
    norm = meta["normalisation"]
    cols = rows[:, 1:7] if variant == "pressures" else rows[:, 1:10]
    feats = (cols - np.array(norm["input_mean"])) / np.array(norm["input_std"])
    want = np.stack([feats[w : w + 4] for w in range(12)])
    np.testing.assert_allclose(x.numpy(), want, atol=1e-5)

    # De-normalised predictions in mm agree too.
    pos = y * np.array(norm["output_std"]) + np.array(norm["output_mean"])
    if meta["target"] == "delta":
        pos = pos + rows[3:15, 7:10]
    np.testing.assert_allclose(pos, np.array(dump["positions"]), atol=1e-3)


def test_bad_weight_file_is_a_clear_error(tmp_path):
    data = tmp_path / "babble.csv"
    run("babble", "--out", data, "--samples", 200, "--seed", 4)
    cfg = tmp_path / "train.toml"
    cfg.write_text("[train]\nhidden = 8\n")
    model_dir = tmp_path / "model"
    run("train-dynamics", "--data", data, "--out", model_dir, "--epochs", 1, "--config", cfg)
    w = model_dir / "surrogate.safetensors"
    w.write_bytes(w.read_bytes()[:100])
    r = subprocess.run([pcm_bin(), "train-dynamics", "--eval", model_dir, "--data", data],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert "surrogate.safetensors" in r.stderr and "truncated" in r.stderr, r.stderr
