//! Weights in safetensors with PyTorch names, plus the JSON metadata record.
//!
//! `DIR/surrogate.safetensors` (all F32, PyTorch gate order i, f, g, o):
//!
//! | tensor         | shape   | PyTorch                                               |
//! |----------------|---------|-------------------------------------------------------|
//! | `weight_ih_l0` | `[4H, I]` | `nn.LSTM(I, H, batch_first=True).weight_ih_l0`        |
//! | `weight_hh_l0` | `[4H, H]` | `.weight_hh_l0`                                       |
//! | `bias_ih_l0`   | `[4H]`    | `.bias_ih_l0` (pcm trains one bias and writes it here) |
//! | `bias_hh_l0`   | `[4H]`    | `.bias_hh_l0` (zeros from pcm)                        |
//! | `fc.weight`    | `[3, H]`  | `nn.Linear(H, 3).weight`                              |
//! | `fc.bias`      | `[3]`     | `nn.Linear(H, 3).bias`                                |
//!
//! In PyTorch:
//!
//! ```text
//! from safetensors.torch import load_file
//! sd = load_file("DIR/surrogate.safetensors"); meta = json.load(open("DIR/surrogate.json"))
//! a = meta["architecture"]
//! lstm = torch.nn.LSTM(a["input_size"], a["hidden_size"], batch_first=True)
//! fc = torch.nn.Linear(a["hidden_size"], a["output_size"])
//! lstm.load_state_dict({k: v for k, v in sd.items() if not k.startswith("fc.")})
//! fc.load_state_dict({"weight": sd["fc.weight"], "bias": sd["fc.bias"]})
//! y = fc(lstm(x)[0][:, -1])   # x: `[B, 4, I]` normalised as in meta["normalisation"]
//! ```
//!
//! `DIR/surrogate.json` is a [`Metadata`] record. Loading checks the format, the architecture,
//! every tensor's presence, dtype, shape and finiteness, and rejects unexpected tensors.

use super::data::{Normalisation, Target, Variant, WINDOW};
use super::lstm::{Lstm, LstmShape};
use super::model::SurrogateModel;
use super::SurrogateError;
use pcm_core::fsio::write_atomic;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// File name of the weights inside a model directory.
pub const WEIGHTS_FILE: &str = "surrogate.safetensors";
/// File name of the metadata record inside a model directory.
pub const JSON_FILE: &str = "surrogate.json";
/// Value of [`Metadata::format`].
pub const FORMAT: &str = "pcm-lstm-surrogate";
/// Current [`Metadata::format_version`].
pub const FORMAT_VERSION: u32 = 1;

/// The network architecture, as recorded in the metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Architecture {
    /// Always "lstm".
    pub kind: String,
    /// LSTM layers (1).
    pub num_layers: usize,
    /// Input features per step I.
    pub input_size: usize,
    /// Hidden units H.
    pub hidden_size: usize,
    /// Outputs of the dense head (3).
    pub output_size: usize,
    /// Steps per window (T + 1 = 4).
    pub window: usize,
    /// Gate order of the 4H rows: "ifgo" (PyTorch).
    pub gate_order: String,
    /// Tensor dtype ("F32").
    pub dtype: String,
    /// Expected tensor shapes by name.
    pub tensors: BTreeMap<String, Vec<usize>>,
}

impl Architecture {
    /// The architecture of a shape.
    pub fn of(shape: &LstmShape) -> Self {
        Self {
            kind: "lstm".into(),
            num_layers: 1,
            input_size: shape.input,
            hidden_size: shape.hidden,
            output_size: shape.output,
            window: shape.steps,
            gate_order: "ifgo".into(),
            dtype: "F32".into(),
            tensors: tensor_shapes(shape)
                .into_iter()
                .map(|(k, v)| (k.to_string(), v))
                .collect(),
        }
    }
}

fn tensor_shapes(s: &LstmShape) -> Vec<(&'static str, Vec<usize>)> {
    let g = 4 * s.hidden;
    vec![
        ("weight_ih_l0", vec![g, s.input]),
        ("weight_hh_l0", vec![g, s.hidden]),
        ("bias_ih_l0", vec![g]),
        ("bias_hh_l0", vec![g]),
        ("fc.weight", vec![s.output, s.hidden]),
        ("fc.bias", vec![s.output]),
    ]
}

/// Physical units of the inputs and outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Units {
    /// "kPa".
    pub pressure: String,
    /// "mm".
    pub position: String,
    /// "s".
    pub time: String,
}

impl Default for Units {
    fn default() -> Self {
        Self {
            pressure: "kPa".into(),
            position: "mm".into(),
            time: "s".into(),
        }
    }
}

/// The JSON metadata record stored as `DIR/surrogate.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metadata {
    /// [`FORMAT`].
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Version of pcm-surrogate that wrote the file.
    pub crate_version: String,
    /// The network.
    pub architecture: Architecture,
    /// Input variant.
    pub variant: Variant,
    /// Output target.
    pub target: Target,
    /// Input channel names per step.
    pub inputs: Vec<String>,
    /// Output channel names.
    pub outputs: Vec<String>,
    /// Units.
    pub units: Units,
    /// Standardisation of inputs and outputs.
    pub normalisation: Normalisation,
    /// Control period of the training data (s).
    pub dt_s: f64,
    /// Pressure limit (kPa): commands are clamped to [0, p_max].
    pub p_max_kpa: f64,
    /// Tip position at rest, all pressures zero (mm): the first row of the training data
    /// (`pcm babble` starts settled at zero pressure). The start of every settled reset.
    pub rest_position_mm: [f64; 3],
    /// The training configuration and final metrics, as written by the trainer.
    #[serde(default)]
    pub training: serde_json::Value,
}

impl Metadata {
    /// A record for a freshly built model.
    pub fn new(
        shape: &LstmShape,
        variant: Variant,
        target: Target,
        normalisation: Normalisation,
        dt_s: f64,
        p_max_kpa: f64,
        rest_position_mm: [f64; 3],
    ) -> Self {
        let outputs = match target {
            Target::Absolute => ["x", "y", "z"],
            Target::Delta => ["dx", "dy", "dz"],
        };
        Self {
            format: FORMAT.into(),
            format_version: FORMAT_VERSION,
            crate_version: env!("CARGO_PKG_VERSION").into(),
            architecture: Architecture::of(shape),
            variant,
            target,
            inputs: variant
                .input_names()
                .into_iter()
                .map(String::from)
                .collect(),
            outputs: outputs.into_iter().map(String::from).collect(),
            units: Units::default(),
            normalisation,
            dt_s,
            p_max_kpa,
            rest_position_mm,
            training: serde_json::Value::Null,
        }
    }
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> SurrogateError + '_ {
    move |cause| SurrogateError::Io {
        path: path.to_path_buf(),
        cause,
    }
}

struct F32Tensor {
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

impl safetensors::View for &F32Tensor {
    fn dtype(&self) -> Dtype {
        Dtype::F32
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

fn f32_tensor(shape: Vec<usize>, values: impl Iterator<Item = f32>) -> F32Tensor {
    let bytes = values.flat_map(f32::to_le_bytes).collect();
    F32Tensor { shape, bytes }
}

/// The six PyTorch tensors of a network, row-major, in PyTorch layout.
fn to_torch(lstm: &Lstm<f32>) -> Vec<(&'static str, F32Tensor)> {
    let s = lstm.shape;
    let (ni, nh, no, g4, zw) = (s.input, s.hidden, s.output, s.gates(), s.z_width());
    let p = &lstm.params;
    let wt = &p[..s.off_b()];
    // weight_ih[r][i] = Wt[i][r]; weight_hh[r][j] = Wt[I + j][r]; fc.weight[o][j] = Vt[j][o].
    let w_ih = f32_tensor(
        vec![g4, ni],
        (0..g4).flat_map(|r| (0..ni).map(move |i| wt[i * g4 + r])),
    );
    let w_hh = f32_tensor(
        vec![g4, nh],
        (0..g4).flat_map(|r| (ni..zw).map(move |i| wt[i * g4 + r])),
    );
    let b = f32_tensor(vec![g4], p[s.off_b()..s.off_v()].iter().copied());
    let b0 = f32_tensor(vec![g4], std::iter::repeat_n(0.0, g4));
    let vt = &p[s.off_v()..s.off_c()];
    let fw = f32_tensor(
        vec![no, nh],
        (0..no).flat_map(|o| (0..nh).map(move |j| vt[j * no + o])),
    );
    let fb = f32_tensor(vec![no], p[s.off_c()..].iter().copied());
    vec![
        ("weight_ih_l0", w_ih),
        ("weight_hh_l0", w_hh),
        ("bias_ih_l0", b),
        ("bias_hh_l0", b0),
        ("fc.weight", fw),
        ("fc.bias", fb),
    ]
}

/// Write `model` to `dir` (created if missing): the weights, then the metadata, each atomically.
///
/// # Errors
/// [`SurrogateError::Io`] naming the file.
pub fn save(model: &SurrogateModel, dir: &Path) -> Result<(), SurrogateError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let wpath = dir.join(WEIGHTS_FILE);
    let tensors = to_torch(&model.lstm);
    let mut info = std::collections::HashMap::new();
    info.insert("format".to_string(), "pt".to_string());
    info.insert("pcm_format".to_string(), FORMAT.to_string());
    let bytes =
        safetensors::serialize(tensors.iter().map(|(n, t)| (*n, t)), Some(info)).map_err(|e| {
            SurrogateError::SafeTensors {
                path: wpath.clone(),
                message: e.to_string(),
            }
        })?;
    let bytes = canonical_header(bytes);
    write_atomic(&wpath, |w| w.write_all(&bytes)).map_err(io_err(&wpath))?;
    let jpath = dir.join(JSON_FILE);
    let json = serde_json::to_vec_pretty(&model.meta).map_err(|cause| SurrogateError::Json {
        path: jpath.clone(),
        cause,
    })?;
    write_atomic(&jpath, |w| {
        w.write_all(&json)?;
        w.write_all(b"\n")
    })
    .map_err(io_err(&jpath))?;
    Ok(())
}

/// The same safetensors file with its JSON header's keys in sorted order, so that a model
/// saves to the same bytes every time: `safetensors::serialize` takes the metadata as a
/// `HashMap`, whose order changes from process to process. The header keeps its length (the
/// same keys and values; padded with spaces to the same 8-byte multiple), so the tensor data
/// and every offset stay where they were. Anything unexpected returns the bytes as they came.
fn canonical_header(bytes: Vec<u8>) -> Vec<u8> {
    let Some(n) = bytes
        .get(..8)
        .and_then(|b| <[u8; 8]>::try_from(b).ok())
        .map(u64::from_le_bytes)
        .and_then(|n| usize::try_from(n).ok())
    else {
        return bytes;
    };
    let Some(header) = bytes.get(8..8 + n) else {
        return bytes;
    };
    // serde_json's map is a BTreeMap (no `preserve_order`): parsing sorts every object's keys.
    let sorted = match serde_json::from_slice::<serde_json::Value>(header) {
        Ok(v) => v.to_string().into_bytes(),
        Err(_) => return bytes,
    };
    if sorted.len() > n {
        return bytes;
    }
    let mut out = Vec::with_capacity(bytes.len());
    out.extend_from_slice(&bytes[..8]);
    out.extend_from_slice(&sorted);
    out.resize(8 + n, b' ');
    out.extend_from_slice(&bytes[8 + n..]);
    out
}

fn format_err(path: &Path, message: String) -> SurrogateError {
    SurrogateError::Format {
        path: path.to_path_buf(),
        message,
    }
}

/// Read and check the metadata record `DIR/surrogate.json`.
///
/// # Errors
/// [`SurrogateError::Io`], [`SurrogateError::Json`], or [`SurrogateError::Format`] for another
/// format, format version or architecture.
pub fn load_metadata(dir: &Path) -> Result<Metadata, SurrogateError> {
    let jpath = dir.join(JSON_FILE);
    let text = std::fs::read(&jpath).map_err(io_err(&jpath))?;
    let meta: Metadata = serde_json::from_slice(&text).map_err(|cause| SurrogateError::Json {
        path: jpath.clone(),
        cause,
    })?;
    if meta.format != FORMAT {
        return Err(format_err(
            &jpath,
            format!("format is `{}`, expected `{FORMAT}`", meta.format),
        ));
    }
    if meta.format_version != FORMAT_VERSION {
        return Err(format_err(
            &jpath,
            format!(
                "format version {} is not supported (this build reads version {FORMAT_VERSION})",
                meta.format_version
            ),
        ));
    }
    let a = &meta.architecture;
    let mut problems = Vec::new();
    if a.kind != "lstm" {
        problems.push(format!("kind `{}` (expected `lstm`)", a.kind));
    }
    if a.num_layers != 1 {
        problems.push(format!("{} layers (expected 1)", a.num_layers));
    }
    if a.gate_order != "ifgo" {
        problems.push(format!("gate order `{}` (expected `ifgo`)", a.gate_order));
    }
    if a.dtype != "F32" {
        problems.push(format!("dtype `{}` (expected `F32`)", a.dtype));
    }
    if a.window != WINDOW {
        problems.push(format!("window {} (expected {WINDOW})", a.window));
    }
    if a.output_size != 3 {
        problems.push(format!("output size {} (expected 3)", a.output_size));
    }
    if a.input_size != meta.variant.input_size() {
        problems.push(format!(
            "input size {} does not match variant `{}` ({} inputs)",
            a.input_size,
            meta.variant,
            meta.variant.input_size()
        ));
    }
    if a.hidden_size == 0 || a.hidden_size > 65_536 {
        problems.push(format!("hidden size {}", a.hidden_size));
    }
    if meta.variant == Variant::Pressures && meta.target == Target::Delta {
        problems.push("target `delta` needs the narx variant".into());
    }
    if !(meta.dt_s.is_finite() && meta.dt_s > 0.0) {
        problems.push(format!("dt_s = {}", meta.dt_s));
    }
    if !(meta.p_max_kpa.is_finite() && meta.p_max_kpa > 0.0) {
        problems.push(format!("p_max_kpa = {}", meta.p_max_kpa));
    }
    if meta.rest_position_mm.iter().any(|v| !v.is_finite()) {
        problems.push(format!("rest_position_mm = {:?}", meta.rest_position_mm));
    }
    if let Err(m) = meta.normalisation.check(a.input_size) {
        problems.push(m);
    }
    if !problems.is_empty() {
        return Err(format_err(
            &jpath,
            format!("unsupported architecture: {}", problems.join("; ")),
        ));
    }
    Ok(meta)
}

fn read_f32(path: &Path, name: &str, view: &TensorView<'_>) -> Result<Vec<f32>, SurrogateError> {
    if view.dtype() != Dtype::F32 {
        return Err(SurrogateError::Tensor {
            path: path.to_path_buf(),
            tensor: name.into(),
            message: format!("dtype {:?}, expected F32", view.dtype()),
        });
    }
    let v: Vec<f32> = view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(SurrogateError::Tensor {
            path: path.to_path_buf(),
            tensor: name.into(),
            message: format!("element {i} is {}", v[i]),
        });
    }
    Ok(v)
}

/// Load a model directory written by [`save`] (or by PyTorch with the same names and the
/// metadata record).
///
/// # Errors
/// Those of [`load_metadata`]; [`SurrogateError::SafeTensors`] for a truncated or corrupt
/// weight file; [`SurrogateError::MissingTensor`], [`SurrogateError::Shape`],
/// [`SurrogateError::Tensor`] (dtype, NaN/inf), or [`SurrogateError::Format`] for an unexpected
/// tensor (another architecture).
pub fn load(dir: &Path) -> Result<SurrogateModel, SurrogateError> {
    let meta = load_metadata(dir)?;
    let wpath: PathBuf = dir.join(WEIGHTS_FILE);
    let bytes = std::fs::read(&wpath).map_err(io_err(&wpath))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| SurrogateError::SafeTensors {
        path: wpath.clone(),
        message: e.to_string(),
    })?;
    let a = &meta.architecture;
    let shape = LstmShape {
        input: a.input_size,
        hidden: a.hidden_size,
        output: a.output_size,
        steps: a.window,
    };
    let expected = tensor_shapes(&shape);
    for name in st.names() {
        if !expected.iter().any(|(n, _)| *n == name) {
            return Err(format_err(
                &wpath,
                format!(
                    "unexpected tensor `{name}`: not a one-layer LSTM + dense head (another architecture?)"
                ),
            ));
        }
    }
    let mut tensors = BTreeMap::new();
    for (name, want) in &expected {
        let view = st.tensor(name).map_err(|_| SurrogateError::MissingTensor {
            path: wpath.clone(),
            tensor: name.to_string(),
        })?;
        if view.shape() != want.as_slice() {
            return Err(SurrogateError::Shape {
                path: wpath.clone(),
                tensor: name.to_string(),
                expected: want.clone(),
                found: view.shape().to_vec(),
            });
        }
        tensors.insert(*name, read_f32(&wpath, name, &view)?);
    }
    let (ni, nh, no, g4) = (shape.input, shape.hidden, shape.output, shape.gates());
    let mut params = vec![0.0f32; shape.n_params()];
    let w_ih = &tensors["weight_ih_l0"];
    let w_hh = &tensors["weight_hh_l0"];
    for r in 0..g4 {
        for i in 0..ni {
            params[i * g4 + r] = w_ih[r * ni + i];
        }
        for j in 0..nh {
            params[(ni + j) * g4 + r] = w_hh[r * nh + j];
        }
    }
    let (b_ih, b_hh) = (&tensors["bias_ih_l0"], &tensors["bias_hh_l0"]);
    for r in 0..g4 {
        params[shape.off_b() + r] = b_ih[r] + b_hh[r];
    }
    let fw = &tensors["fc.weight"];
    for o in 0..no {
        for j in 0..nh {
            params[shape.off_v() + j * no + o] = fw[o * nh + j];
        }
    }
    params[shape.off_c()..].copy_from_slice(&tensors["fc.bias"]);
    Ok(SurrogateModel {
        lstm: Lstm { shape, params },
        meta,
    })
}
