//! A trained surrogate: the f32 network with its metadata and normalisation, and batched
//! prediction in physical units.

use super::data::{Target, Variant, WINDOW};
use super::io::Metadata;
use super::lstm::{Lstm, Workspace};
use pcm_core::{Position, Pressures};

/// Control periods of constant command that [`SurrogateModel::settle`] rolls out.
pub const SETTLE_STEPS: usize = 30;

/// The network (f32) and everything needed to use it: variant, target, normalisation, dt, p_max.
#[derive(Debug, Clone)]
pub struct SurrogateModel {
    /// The LSTM and its head.
    pub lstm: Lstm<f32>,
    /// The metadata record written next to the weights.
    pub meta: Metadata,
}

/// One window of raw history: rows k−3..k as (pressures kPa, positions mm).
pub type RawWindow = ([Pressures; WINDOW], [Position; WINDOW]);

impl SurrogateModel {
    /// An untrained model with PyTorch's default initialisation (seeded), a typical input
    /// normalisation (pressures 300 ± 170 kPa, positions (0, 0, 750) ± (100, 100, 50) mm) and
    /// unit output scale, rest at (0, 0, 830) mm, dt 0.1 s, p_max 600 kPa:
    /// for tests and benchmarks of the machinery, not for predictions.
    pub fn untrained(variant: Variant, hidden: usize, seed: u64) -> Self {
        use rand::SeedableRng;
        let shape = super::lstm::LstmShape {
            input: variant.input_size(),
            hidden,
            output: 3,
            steps: WINDOW,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let lstm = Lstm::init(shape, &mut rng);
        let mut input_mean = vec![300.0; pcm_core::N_MUSCLES];
        let mut input_std = vec![170.0; pcm_core::N_MUSCLES];
        if variant == Variant::Narx {
            input_mean.extend([0.0, 0.0, 750.0]);
            input_std.extend([100.0, 100.0, 50.0]);
        }
        let norm = super::data::Normalisation {
            input_mean,
            input_std,
            output_mean: [0.0; 3],
            output_std: [1.0; 3],
            position_mean: [0.0, 0.0, 830.0],
            position_std: [100.0, 100.0, 50.0],
        };
        let target = variant.default_target();
        let meta = Metadata::new(&shape, variant, target, norm, 0.1, 600.0, [0.0, 0.0, 830.0]);
        Self { lstm, meta }
    }

    /// The input variant.
    pub fn variant(&self) -> Variant {
        self.meta.variant
    }

    /// The output target.
    pub fn target(&self) -> Target {
        self.meta.target
    }

    /// A workspace for batches of up to `capacity` windows (inference).
    pub fn workspace(&self, capacity: usize) -> Workspace<f32> {
        Workspace::new(&self.lstm.shape, capacity.max(1), false)
    }

    /// Predict x_{k+1} (mm) for each raw window (rows k−3..k); `inputs` and `out` are scratch
    /// buffers resized as needed.
    pub fn predict(
        &self,
        windows: &[RawWindow],
        ws: &mut Workspace<f32>,
        inputs: &mut Vec<f32>,
        out: &mut Vec<f32>,
        result: &mut Vec<Position>,
    ) {
        let ni = self.lstm.shape.input;
        let n = windows.len();
        result.clear();
        if n == 0 {
            return;
        }
        if ws.capacity() < n {
            *ws = self.workspace(n);
        }
        inputs.resize(n * WINDOW * ni, 0.0);
        out.resize(n * 3, 0.0);
        let norm = &self.meta.normalisation;
        for (w, (u, x)) in windows.iter().enumerate() {
            for t in 0..WINDOW {
                let off = (w * WINDOW + t) * ni;
                norm.input_into(&u[t], &x[t], &mut inputs[off..off + ni]);
            }
        }
        self.lstm.forward(inputs, n, ws, out);
        for (w, (_, x)) in windows.iter().enumerate() {
            result.push(norm.output_to_position(
                self.meta.target,
                &out[w * 3..w * 3 + 3],
                &x[WINDOW - 1],
            ));
        }
    }

    /// A settled window under constant pressures `p`: starting from the recorded rest state
    /// (zero pressure, [`Metadata::rest_position_mm`]), the model's own open-loop rollout under
    /// the constant command `p` for [`SETTLE_STEPS`] control periods (3 s at dt = 0.1 s: every lag
    /// of the arm has died out). The window's rows are the last four (p, x̂) of that rollout;
    /// its current position is the last prediction. At p = 0 it is the rest state itself.
    pub fn settle(&self, p: &Pressures, ws: &mut Workspace<f32>) -> RawWindow {
        let rest = self.meta.rest_position_mm;
        let mut state: RawWindow = ([[0.0; pcm_core::N_MUSCLES]; WINDOW], [rest; WINDOW]);
        if p.iter().all(|&v| v == 0.0) {
            return state;
        }
        let (mut inputs, mut out, mut res) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..SETTLE_STEPS {
            state.0[WINDOW - 1] = *p;
            self.predict(
                std::slice::from_ref(&state),
                ws,
                &mut inputs,
                &mut out,
                &mut res,
            );
            state.0.copy_within(1.., 0);
            state.1.copy_within(1.., 0);
            state.1[WINDOW - 1] = res[0];
        }
        state.0[WINDOW - 1] = *p;
        state
    }
}
