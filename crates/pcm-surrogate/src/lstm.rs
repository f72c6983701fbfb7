//! One LSTM layer + a dense head over short windows, with a batched forward pass and
//! backpropagation through time written by hand.
//!
//! For a window of S steps with inputs x_0..x_{S−1} (each of size I), hidden size H and output
//! size O (PyTorch `nn.LSTM` equations and gate order i, f, g, o; h_{−1} = c_{−1} = 0):
//!
//! ```text
//! a_t = W_ih x_t + W_hh h_{t−1} + b            (4H; b = b_ih + b_hh)
//! i = σ(a_i), f = σ(a_f), g = tanh(a_g), o = σ(a_o)
//! c_t = f ⊙ c_{t−1} + i ⊙ g,   h_t = o ⊙ tanh(c_t)
//! y = V h_{S−1} + c                               (O; the dense head `fc`)
//! ```
//!
//! Layout for speed: the fused weight matrix is stored transposed, `Wt = [W_ih | W_hh]ᵀ` of shape
//! (I+H) × 4H row-major, so that one step of B windows is one product
//! `A_t (B×4H) = Z_t (B×(I+H)) · Wt` with `Z_t = [x_t | h_{t−1}]` row-wise; at t = 0 only the
//! input rows of Wt are used (h_{−1} = 0). The head is stored as `Vt = Vᵀ` (H × O).
//! The flat parameter vector is `[Wt, b, Vt, c]` ([`LstmShape`] gives the offsets).
//!
//! The training passes ([`Lstm::forward`] on a training workspace, [`Lstm::backward`]) are
//! [`crate::split`]'s with one part, checked here against central differences in f64;
//! [`crate::train()`] runs them with the hidden units split across the threads.

use crate::split::{SplitLayout, SplitPass};
use pcm_num::{gemm, gemm_rows, lstm_cell, Float, Par, View, ViewMut};
use rand::Rng;

/// |v| below which cell states and gate gradients are set to 0: keeps every number the
/// products see normal (subnormal f32 arithmetic is ~100× slower on x86; saturated gates
/// produce them otherwise). Far below anything that changes a result.
pub(crate) const FLUSH: f64 = 1e-30;

/// Sizes of an [`Lstm`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LstmShape {
    /// Input features per step I.
    pub input: usize,
    /// Hidden units H.
    pub hidden: usize,
    /// Outputs of the dense head O.
    pub output: usize,
    /// Steps per window S (T + 1).
    pub steps: usize,
}

impl LstmShape {
    /// Width of a row of Z: I + H.
    pub fn z_width(&self) -> usize {
        self.input + self.hidden
    }
    /// Gate width 4H.
    pub fn gates(&self) -> usize {
        4 * self.hidden
    }
    /// Offset of b in the flat parameter vector.
    pub fn off_b(&self) -> usize {
        self.z_width() * self.gates()
    }
    /// Offset of Vt.
    pub fn off_v(&self) -> usize {
        self.off_b() + self.gates()
    }
    /// Offset of c.
    pub fn off_c(&self) -> usize {
        self.off_v() + self.hidden * self.output
    }
    /// Total number of parameters.
    pub fn n_params(&self) -> usize {
        self.off_c() + self.output
    }
}

/// An LSTM layer with a dense head; parameters in one flat vector (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Lstm<T> {
    /// The sizes.
    pub shape: LstmShape,
    /// `[Wt, b, Vt, c]`, length [`LstmShape::n_params`].
    pub params: Vec<T>,
}

/// Preallocated buffers for a forward (and backward) pass over up to `capacity` windows.
#[derive(Debug, Clone)]
pub struct Workspace<T> {
    capacity: usize,
    /// Inference: Z of the current and the next step, the gates, c and h_{S−1}.
    z: Vec<T>,
    gates: Vec<T>,
    c: Vec<T>,
    h_last: Vec<T>,
    /// Training: the passes of [`crate::split`] with one part, and their gradient.
    train: Option<Box<(SplitPass<T>, Vec<T>)>>,
}

impl<T: Float> Workspace<T> {
    /// Buffers for up to `capacity` windows. `train` keeps every step's activations, as the
    /// backward pass needs; inference (`false`) keeps only the current step.
    pub fn new(shape: &LstmShape, capacity: usize, train: bool) -> Self {
        let zero = |n: usize| vec![T::ZERO; n];
        if train {
            let pass = SplitPass::new(SplitLayout::new(*shape, 1), capacity);
            return Self {
                capacity,
                z: Vec::new(),
                gates: Vec::new(),
                c: Vec::new(),
                h_last: Vec::new(),
                train: Some(Box::new((pass, zero(shape.n_params())))),
            };
        }
        Self {
            capacity,
            z: zero(2 * capacity * shape.z_width()),
            gates: zero(capacity * shape.gates()),
            c: zero(capacity * shape.hidden),
            h_last: zero(capacity * shape.hidden),
            train: None,
        }
    }

    /// Maximum number of windows per pass.
    pub fn capacity(&self) -> usize {
        self.capacity
    }
}

impl<T: Float> Lstm<T> {
    /// PyTorch's default initialisation: every LSTM weight and bias U(−1/√H, 1/√H), the head
    /// U(−1/√H, 1/√H) (fan-in H).
    pub fn init<R: Rng>(shape: LstmShape, rng: &mut R) -> Self {
        let k = 1.0 / (shape.hidden as f64).sqrt();
        let params = (0..shape.n_params())
            .map(|_| T::from_f64(rng.gen_range(-k..k)))
            .collect();
        Self { shape, params }
    }

    /// Convert the parameters to another float type.
    pub fn cast<U: Float>(&self) -> Lstm<U> {
        Lstm {
            shape: self.shape,
            params: self
                .params
                .iter()
                .map(|v| U::from_f64(v.to_f64()))
                .collect(),
        }
    }

    /// Forward pass over `batch` windows.
    ///
    /// `x` holds the inputs window-major: `x[(w·S + t)·I + i]`; `out` receives the outputs,
    /// `out[w·O + o]`. A training workspace runs [`SplitPass::forward`] with one part: every
    /// step's activations stay in `ws` for [`Lstm::backward`]. An inference workspace takes the
    /// fast path: the gate products by [`pcm_num::gemm_rows`] (no per-call packing of Wt) and
    /// bias, nonlinearities, cell update and h_t in one pass per window by
    /// [`pcm_num::lstm_cell`]; same equations, f32 results within rounding (≈ 1e-7) of the
    /// training path's.
    ///
    /// # Panics
    /// If `batch > ws.capacity()` or the slices are shorter than `batch` windows need.
    pub fn forward(&self, x: &[T], batch: usize, ws: &mut Workspace<T>, out: &mut [T]) {
        let sh = self.shape;
        let (ni, nh, no, ns) = (sh.input, sh.hidden, sh.output, sh.steps);
        let (zw, g4) = (sh.z_width(), sh.gates());
        assert!(
            batch <= ws.capacity,
            "batch {batch} > workspace {}",
            ws.capacity
        );
        assert!(x.len() >= batch * ns * ni && out.len() >= batch * no);
        if let Some(train) = &mut ws.train {
            // One part: the split layout is the standard one.
            train.0.forward(&self.params, x, batch, out);
            return;
        }
        let cap = ws.capacity;
        let wt = &self.params[..sh.off_b()];
        let bias = &self.params[sh.off_b()..sh.off_v()];
        let vt = &self.params[sh.off_v()..sh.off_c()];
        let cb = &self.params[sh.off_c()..];
        for t in 0..ns {
            let z_off = (t % 2) * cap * zw;
            // Inputs of step t into the first I columns of Z_t.
            for w in 0..batch {
                let src = &x[(w * ns + t) * ni..(w * ns + t + 1) * ni];
                ws.z[z_off + w * zw..z_off + w * zw + ni].copy_from_slice(src);
            }
            let gates = &mut ws.gates[..batch * g4];
            let z = &ws.z[z_off..z_off + batch * zw];
            // A_t = Z_t · Wt by the small-m kernel (reads Wt in place, no packing per call);
            // at t = 0 only the input rows (h_{−1} = 0).
            let (za, wa) = if t == 0 {
                (
                    View::with_stride(z, batch, ni, zw),
                    View::new(&wt[..ni * g4], ni, g4),
                )
            } else {
                (View::new(z, batch, zw), View::new(wt, zw, g4))
            };
            gemm_rows(za, wa, ViewMut::new(gates, batch, g4), false);
            // Bias, nonlinearities, cell update and h_t in one fused pass per window; c_t
            // overwrites c_{t−1}, h_t goes straight into Z_{t+1} (or h_last).
            let next_z_off = (t + 1 < ns).then(|| ((t + 1) % 2) * cap * zw);
            for w in 0..batch {
                let row = &ws.gates[w * g4..(w + 1) * g4];
                let cw = &mut ws.c[w * nh..(w + 1) * nh];
                let hdst: &mut [T] = match next_z_off {
                    Some(nz) => &mut ws.z[nz + w * zw + ni..nz + (w + 1) * zw],
                    None => &mut ws.h_last[w * nh..(w + 1) * nh],
                };
                lstm_cell(row, bias, cw, hdst, t == 0, T::from_f64(FLUSH));
            }
        }
        // Head: out = h_last · Vt + c.
        gemm(
            T::ONE,
            View::new(&ws.h_last[..batch * nh], batch, nh),
            View::new(vt, nh, no),
            T::ZERO,
            ViewMut::new(&mut out[..batch * no], batch, no),
            Par::Seq,
        );
        for w in 0..batch {
            for (o, &cv) in out[w * no..(w + 1) * no].iter_mut().zip(cb) {
                *o += cv;
            }
        }
    }

    /// Backpropagation through time for the last [`Lstm::forward`] on `ws` (a training
    /// workspace): given dL/dy in `dy` (`dy[w·O + o]`), **adds** dL/dθ to `grad` (flat layout).
    ///
    /// ```text
    /// dVt += h_{S−1}ᵀ dy, dc += Σ_w dy, dh_{S−1} = dy Vtᵀ; for t = S−1..0:
    /// dc_t = dc_t⁺ + dh_t ⊙ o ⊙ (1 − tanh² c_t)
    /// da_o = dh_t ⊙ tanh c_t ⊙ o(1−o),  da_i = dc_t ⊙ g ⊙ i(1−i)
    /// da_g = dc_t ⊙ i ⊙ (1−g²),         da_f = dc_t ⊙ c_{t−1} ⊙ f(1−f)
    /// dc_{t−1}⁺ = dc_t ⊙ f,  dh_{t−1} = da_t W_hhᵀ,  dWt += Z_tᵀ da_t,  db += Σ_w da_t
    /// ```
    ///
    /// # Panics
    /// If `ws` is not a training workspace or the slices are too short.
    pub fn backward(&self, dy: &[T], ws: &mut Workspace<T>, grad: &mut [T]) {
        let train = ws
            .train
            .as_mut()
            .expect("backward needs a training workspace");
        assert!(grad.len() == self.shape.n_params());
        let (pass, g) = &mut **train;
        pass.backward(&self.params, dy, g);
        for (a, &b) in grad.iter_mut().zip(g.iter()) {
            *a += b;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn setup(batch: usize) -> (Lstm<f64>, Vec<f64>, Vec<f64>) {
        let shape = LstmShape {
            input: 3,
            hidden: 5,
            output: 2,
            steps: 4,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut l = Lstm::<f64>::init(shape, &mut rng);
        // Larger weights than the default init, so every gate is away from its linear regime.
        for p in &mut l.params {
            *p *= 2.5;
        }
        let x = (0..batch * shape.steps * shape.input)
            .map(|_| rng.gen_range(-1.5..1.5))
            .collect();
        let t = (0..batch * shape.output)
            .map(|_| rng.gen_range(-1.0..1.0))
            .collect();
        (l, x, t)
    }

    /// L = ½ Σ (y − t)².
    fn loss(l: &Lstm<f64>, x: &[f64], t: &[f64], batch: usize) -> f64 {
        let mut ws = Workspace::new(&l.shape, batch, false);
        let mut y = vec![0.0; batch * l.shape.output];
        l.forward(x, batch, &mut ws, &mut y);
        y.iter().zip(t).map(|(a, b)| 0.5 * (a - b) * (a - b)).sum()
    }

    #[test]
    fn bptt_matches_central_differences_for_every_parameter() {
        let batch = 3;
        let (l, x, t) = setup(batch);
        let mut ws = Workspace::new(&l.shape, batch, true);
        let mut y = vec![0.0; batch * l.shape.output];
        l.forward(&x, batch, &mut ws, &mut y);
        let dy: Vec<f64> = y.iter().zip(&t).map(|(a, b)| a - b).collect();
        let mut grad = vec![0.0; l.shape.n_params()];
        l.backward(&dy, &mut ws, &mut grad);
        let eps = 1e-5;
        let mut worst = 0.0f64;
        for (k, &gk) in grad.iter().enumerate() {
            let mut lp = l.clone();
            lp.params[k] += eps;
            let mut lm = l.clone();
            lm.params[k] -= eps;
            let fd = (loss(&lp, &x, &t, batch) - loss(&lm, &x, &t, batch)) / (2.0 * eps);
            let scale = gk.abs().max(fd.abs()).max(1e-7);
            let rel = (gk - fd).abs() / scale;
            worst = worst.max(rel);
            assert!(
                rel < 1e-6,
                "parameter {k}: bptt {gk} vs fd {fd} (rel {rel:e})"
            );
        }
        assert!(worst < 1e-6);
    }

    #[test]
    fn backward_accumulates_and_partial_batches_match_full_ones() {
        let (l, x, t) = setup(4);
        let sh = l.shape;
        let per = sh.steps * sh.input;
        // Gradient of windows {0,1} + gradient of {2,3} (capacity 4, partial batches)
        // = gradient of all four at once.
        let grad_of = |w0: usize, n: usize, grad: &mut Vec<f64>| {
            let mut ws = Workspace::new(&sh, 4, true);
            let mut y = vec![0.0; n * sh.output];
            l.forward(&x[w0 * per..(w0 + n) * per], n, &mut ws, &mut y);
            let dy: Vec<f64> = (0..n * sh.output)
                .map(|k| y[k] - t[w0 * sh.output + k])
                .collect();
            l.backward(&dy, &mut ws, grad);
        };
        let mut g_parts = vec![0.0; sh.n_params()];
        grad_of(0, 2, &mut g_parts);
        grad_of(2, 2, &mut g_parts);
        let mut g_all = vec![0.0; sh.n_params()];
        grad_of(0, 4, &mut g_all);
        for (a, b) in g_parts.iter().zip(&g_all) {
            assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }

    #[test]
    fn inference_and_training_workspaces_agree_and_f32_tracks_f64() {
        let (l, x, _) = setup(3);
        let sh = l.shape;
        let mut y_inf = vec![0.0; 3 * sh.output];
        let mut y_tr = vec![0.0; 3 * sh.output];
        l.forward(&x, 3, &mut Workspace::new(&sh, 5, false), &mut y_inf);
        l.forward(&x, 3, &mut Workspace::new(&sh, 3, true), &mut y_tr);
        assert_eq!(y_inf, y_tr);
        // One window alone gives the same output as inside the batch.
        let mut y1 = vec![0.0; sh.output];
        let per = sh.steps * sh.input;
        l.forward(
            &x[per..2 * per],
            1,
            &mut Workspace::new(&sh, 1, false),
            &mut y1,
        );
        for o in 0..sh.output {
            assert!((y1[o] - y_inf[sh.output + o]).abs() < 1e-14);
        }
        let l32 = l.cast::<f32>();
        let x32: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let mut y32 = vec![0.0f32; 3 * sh.output];
        l32.forward(&x32, 3, &mut Workspace::new(&sh, 3, false), &mut y32);
        for (a, b) in y32.iter().zip(&y_inf) {
            assert!((*a as f64 - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    /// The inference path at the real size (H = 200: full 80-column panels of the product and
    /// the 8-lane tail of the fused cell) for batch sizes around the 5-row (AVX-512) and 6-row
    /// (AVX2) tiles of the product: every window
    /// of a batch equals the same window alone, and the f64 training-workspace forward (faer
    /// products, exact activations), within 1e-5.
    #[test]
    fn f32_inference_batches_match_single_windows_and_the_f64_reference() {
        let shape = LstmShape {
            input: 9,
            hidden: 200,
            output: 3,
            steps: 4,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let l64 = Lstm::<f64>::init(shape, &mut rng);
        let l32 = l64.cast::<f32>();
        let per = shape.steps * shape.input;
        let n_max = 33;
        let x: Vec<f32> = (0..n_max * per).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let mut y_ref = vec![0.0f64; n_max * 3];
        l64.forward(
            &x64,
            n_max,
            &mut Workspace::new(&shape, n_max, true),
            &mut y_ref,
        );
        let mut ws1 = Workspace::new(&shape, 1, false);
        let y_one: Vec<f32> = (0..n_max)
            .flat_map(|w| {
                let mut y = [0.0f32; 3];
                l32.forward(&x[w * per..(w + 1) * per], 1, &mut ws1, &mut y);
                y
            })
            .collect();
        for n in [1usize, 4, 5, 6, 10, 16, 17, 33] {
            let mut ws = Workspace::new(&shape, n_max, false);
            let mut y = vec![f32::NAN; n * 3];
            l32.forward(&x[..n * per], n, &mut ws, &mut y);
            for k in 0..n * 3 {
                assert!(
                    (y[k] - y_one[k]).abs() <= 1e-5 * (1.0 + y_one[k].abs()),
                    "B={n} output {k}: batch {} vs alone {}",
                    y[k],
                    y_one[k]
                );
                assert!(
                    (y[k] as f64 - y_ref[k]).abs() <= 1e-5 * (1.0 + y_ref[k].abs()),
                    "B={n} output {k}: f32 {} vs f64 {}",
                    y[k],
                    y_ref[k]
                );
            }
        }
    }

    #[test]
    fn forward_matches_a_direct_scalar_implementation() {
        let (l, x, _) = setup(1);
        let sh = l.shape;
        let (ni, nh, g4) = (sh.input, sh.hidden, sh.gates());
        let wt = &l.params[..sh.off_b()];
        let b = &l.params[sh.off_b()..sh.off_v()];
        let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
        let (mut h, mut c) = (vec![0.0; nh], vec![0.0; nh]);
        for t in 0..sh.steps {
            let xt = &x[t * ni..(t + 1) * ni];
            let a: Vec<f64> = (0..g4)
                .map(|r| {
                    let mut s = b[r];
                    for i in 0..ni {
                        s += wt[i * g4 + r] * xt[i];
                    }
                    for j in 0..nh {
                        s += wt[(ni + j) * g4 + r] * h[j];
                    }
                    s
                })
                .collect();
            for j in 0..nh {
                let (i, f, g, o) = (
                    sig(a[j]),
                    sig(a[nh + j]),
                    a[2 * nh + j].tanh(),
                    sig(a[3 * nh + j]),
                );
                c[j] = f * c[j] + i * g;
                h[j] = o * c[j].tanh();
            }
        }
        let vt = &l.params[sh.off_v()..sh.off_c()];
        let mut y = vec![0.0; sh.output];
        l.forward(&x, 1, &mut Workspace::new(&sh, 1, false), &mut y);
        for o in 0..sh.output {
            let want = l.params[sh.off_c() + o]
                + (0..nh).map(|j| vt[j * sh.output + o] * h[j]).sum::<f64>();
            assert!((y[o] - want).abs() < 1e-13, "{} vs {want}", y[o]);
        }
    }
}
