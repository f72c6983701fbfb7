//! The training passes of an [`Lstm`] (forward and backpropagation through time over a
//! mini-batch) split by hidden units across threads.
//!
//! Part q of P owns the hidden units U_q = [u₀, u₁) and the 4|U_q| gate columns of those units
//! (its i, f, g and o columns). For every step t it computes its gates from the whole batch,
//!
//! ```text
//! A_t[:, U_q] = Z_t · Wt[:, U_q],   Z_t = [x_t | h_{t−1}]   (B × (I+H), h_{−1} = 0),
//! ```
//!
//! and its units' cell update, c_t and h_t; the parts meet once per step to exchange h_t. In the
//! backward pass part q turns dh_t[:, U_q] into its gate gradients da_t[:, U_q] (the equations of
//! [`Lstm::backward`]) and its share of the next hidden gradient,
//!
//! ```text
//! dh_{t−1} = Σ_q da_t[:, U_q] · W_hh[:, U_q]ᵀ        (summed over the parts in order),
//! ```
//!
//! and at the end its columns of the weight gradient, dWt[:, U_q] = Σ_t Z_tᵀ da_t[:, U_q], and
//! of the bias gradient: no part writes another's gradient, so there is nothing to sum.
//!
//! Why: a mini-batch of 32 split into two chunks of 16 windows makes both threads stream the
//! whole 670 KB of Wt several times per batch, from the shared cache. Split by units, each
//! thread reads only its own half of Wt (small enough for a core's L2 cache), its products
//! have all 32 rows, and there is no per-thread gradient to sum. On the 2-core VM of
//! BENCHMARKS.md that took 14–18 % off the training time (bench/results/lstm.md). With one
//! part these are the whole-model passes ([`Lstm::forward`] on a training workspace,
//! [`Lstm::backward`]).
//!
//! The parts run on a [`Team`] (part q on member q, the caller being member 0), not on rayon's
//! pool: the parts meet 2S times per batch, and a rayon region entered from outside the pool
//! costs ≈ 13–24 µs there (the caller wakes a sleeping worker and sleeps itself), against
//! ≈ 1.5 µs for the team, whose members spin between the meetings. Which thread runs a part
//! does not change its arithmetic, so the bits are those of the rayon version.
//!
//! Parameters and gradients are kept in the **split layout** ([`SplitLayout`]): part q's gate
//! columns of Wt, then its bias, as one contiguous block `[Wt_q (I+H) × 4|U_q| | b_q]`, the
//! blocks in part order, then the head `[Vt, c]` as in the standard layout. With one part the
//! split layout is the standard one. Adam is element-wise, so it runs on the split layout as it
//! is; [`SplitLayout::pack`] and [`SplitLayout::unpack`] convert.

use crate::lstm::{Lstm, LstmShape, FLUSH};
use pcm_num::{gemm, sigmoid_inplace, sum_sq, tanh_inplace, Float, Par, Team, View, ViewMut};

/// v, or 0 when |v| < [`FLUSH`] (see there).
#[inline(always)]
fn flush<T: Float>(v: T) -> T {
    if v.abs() < T::from_f64(FLUSH) {
        T::ZERO
    } else {
        v
    }
}

/// One window's gate gradients at one step (the loop of [`SplitPass::backward`]): from the gates
/// `ga = [i f g o]`, tanh c_t, c_{t−1} (`None` at t = 0) and dh_t, it overwrites `ga` with
/// da = [da_i da_f da_g da_o] (unit j's four gates are read before its four gradients are
/// written) and turns dc_t⁺ into dc_{t−1}⁺ in place. All slices are one window's (H or 4H
/// long), so the loop runs without bounds checks and vectorises.
#[inline(always)]
fn gate_grads<T: Float>(ga: &mut [T], tc: &[T], cp: Option<&[T]>, dh: &[T], dc: &mut [T]) {
    let nh = tc.len();
    let (gi, rest) = ga[..4 * nh].split_at_mut(nh);
    let (gf, rest) = rest.split_at_mut(nh);
    let (gg, go) = rest.split_at_mut(nh);
    let (dh, dc, cp) = (&dh[..nh], &mut dc[..nh], cp.map(|c| &c[..nh]));
    for j in 0..nh {
        let (iv, fv, gv, ov) = (gi[j], gf[j], gg[j], go[j]);
        let tcv = tc[j];
        let dct = dc[j] + dh[j] * ov * (T::ONE - tcv * tcv);
        let cpv = cp.map_or(T::ZERO, |c| c[j]);
        gi[j] = flush(dct * gv * iv * (T::ONE - iv));
        gf[j] = flush(dct * cpv * fv * (T::ONE - fv));
        gg[j] = flush(dct * iv * (T::ONE - gv * gv));
        go[j] = flush(dh[j] * tcv * ov * (T::ONE - ov));
        dc[j] = flush(dct * fv);
    }
}

/// One window's gates and cell at one step of [`SplitPass::forward`]: adds the bias to the
/// pre-activations `a = [i f g o]` (4H), activates them in place (σ, σ, tanh, σ), and writes
/// c_t = f ⊙ c_{t−1} + i ⊙ g (flushed; c_{−1} = 0 when `c_prev` is `None`), tanh c_t into `tc`
/// and h_t = o ⊙ tanh c_t into `h`. All slices are one window's and cut to length, so the loops
/// run without bounds checks and vectorise under [`pcm_num::dispatch`] (the same operations in
/// the same order on every instruction set).
#[inline(always)]
fn gates_and_cell<T: Float>(
    a: &mut [T],
    bias: &[T],
    c_prev: Option<&[T]>,
    c: &mut [T],
    tc: &mut [T],
    h: &mut [T],
) {
    let nh = c.len();
    let (a, bias) = (&mut a[..4 * nh], &bias[..4 * nh]);
    for (v, &b) in a.iter_mut().zip(bias) {
        *v += b;
    }
    sigmoid_inplace(&mut a[..2 * nh]);
    tanh_inplace(&mut a[2 * nh..3 * nh]);
    sigmoid_inplace(&mut a[3 * nh..]);
    let (ig, rest) = a.split_at(nh);
    let (fg, rest) = rest.split_at(nh);
    let (gg, og) = rest.split_at(nh);
    let (tc, h, cp) = (&mut tc[..nh], &mut h[..nh], c_prev.map(|c| &c[..nh]));
    for j in 0..nh {
        // c_{−1} = 0 with f · 0 kept, so that the first step's sum is every other step's.
        let cpv = cp.map_or(T::ZERO, |c| c[j]);
        c[j] = flush(fg[j] * cpv + ig[j] * gg[j]);
    }
    h.copy_from_slice(c);
    tanh_inplace(h);
    tc.copy_from_slice(h);
    for (hv, &ov) in h.iter_mut().zip(og) {
        *hv *= ov;
    }
}

/// How the hidden units are split into parts, and the flat split layout of the parameters.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitLayout {
    shape: LstmShape,
    /// Part q's units are `bounds[q]..bounds[q + 1]`.
    bounds: Vec<usize>,
}

impl SplitLayout {
    /// `parts` parts of near-equal size (at least one, at most one per hidden unit).
    pub fn new(shape: LstmShape, parts: usize) -> Self {
        let nh = shape.hidden;
        let p = parts.clamp(1, nh.max(1));
        let bounds = (0..=p).map(|q| q * nh / p).collect();
        Self { shape, bounds }
    }

    /// Number of parts P.
    pub fn parts(&self) -> usize {
        self.bounds.len() - 1
    }

    /// The units of part q.
    fn units(&self, q: usize) -> (usize, usize) {
        (self.bounds[q], self.bounds[q + 1] - self.bounds[q])
    }

    /// Offset of part q's block `[Wt_q | b_q]` in the split layout: (I + H + 1)·4·u₀.
    fn block_offset(&self, q: usize) -> usize {
        (self.shape.z_width() + 1) * 4 * self.bounds[q]
    }

    /// Calls `f(split index, standard index)` for every LSTM weight and bias.
    fn for_each_pair(&self, mut f: impl FnMut(usize, usize)) {
        let sh = self.shape;
        let (nh, zw, g4) = (sh.hidden, sh.z_width(), sh.gates());
        for q in 0..self.parts() {
            let (u0, hq) = self.units(q);
            let off = self.block_offset(q);
            // Rows 0..zw are Wt's, row zw is the bias.
            for r in 0..=zw {
                let std_row = if r < zw { r * g4 } else { sh.off_b() };
                for gate in 0..4 {
                    for u in 0..hq {
                        f(
                            off + r * 4 * hq + gate * hq + u,
                            std_row + gate * nh + u0 + u,
                        );
                    }
                }
            }
        }
    }

    /// Standard flat parameters (or gradients) → split layout.
    ///
    /// # Panics
    /// If either slice is not [`LstmShape::n_params`] long.
    pub fn pack<T: Float>(&self, standard: &[T], split: &mut [T]) {
        let n = self.shape.n_params();
        assert!(standard.len() == n && split.len() == n);
        self.for_each_pair(|s, d| split[s] = standard[d]);
        let head = self.shape.off_v();
        split[head..].copy_from_slice(&standard[head..]);
    }

    /// Split layout → standard flat parameters (or gradients).
    ///
    /// # Panics
    /// If either slice is not [`LstmShape::n_params`] long.
    pub fn unpack<T: Float>(&self, split: &[T], standard: &mut [T]) {
        let n = self.shape.n_params();
        assert!(standard.len() == n && split.len() == n);
        self.for_each_pair(|s, d| standard[d] = split[s]);
        let head = self.shape.off_v();
        standard[head..].copy_from_slice(&split[head..]);
    }
}

/// One part's buffers.
#[derive(Debug, Clone)]
struct Part<T> {
    /// First unit u₀ and number of units |U_q|.
    u0: usize,
    hq: usize,
    /// This part's copy of Z_t = [x_t | h_{t−1}] for every step: S × cap × (I+H).
    z: Vec<T>,
    /// Activated gates [i f g o] of its units: S × cap × 4|U_q|. The backward pass overwrites
    /// step t's with the gate gradients da_t = [da_i da_f da_g da_o] once it has read them
    /// (one buffer instead of two: the batch's working set is 0.4 MB smaller at the default
    /// shape).
    gates: Vec<T>,
    /// c_t and tanh c_t: S × cap × |U_q|.
    c: Vec<T>,
    tc: Vec<T>,
    /// dh_t and dc_t⁺ of its units: cap × |U_q|.
    dh: Vec<T>,
    dc: Vec<T>,
    /// Σg² over this part's gradient block [dWt_q | db_q], from the last backward pass.
    sq: T,
}

/// Buffers and the split of one training pass over up to `capacity` windows.
#[derive(Debug, Clone)]
pub struct SplitPass<T> {
    layout: SplitLayout,
    capacity: usize,
    /// The batch of the last forward pass, while its activations are intact:
    /// [`SplitPass::backward`] takes it, because it overwrites the gates with their gradients
    /// (one backward pass per forward pass).
    pending: Option<usize>,
    /// Size of a part's block in `h` (cap × the largest |U_q|).
    h_block: usize,
    parts: Vec<Part<T>>,
    /// h_t of the current and the previous step, by part: 2 × P × `h_block`.
    h: Vec<T>,
    /// Each part's share of dh_{t−1}, for two steps: 2 × P × cap × H.
    partial: Vec<T>,
    /// h_{S−1} of the whole batch, standard layout: cap × H.
    h_last: Vec<T>,
    /// Σg² over the head's gradient [dVt, dc], from the last backward pass.
    head_sq: T,
    /// One thread per part: part q runs on member q, and the team's members spin between
    /// the steps' meetings (2 × S per batch) instead of waking from sleep.
    team: Team,
}

impl<T: Float> SplitPass<T> {
    /// Buffers for batches of up to `capacity` windows, split as `layout` says.
    pub fn new(layout: SplitLayout, capacity: usize) -> Self {
        let sh = layout.shape;
        let (ns, nh, zw) = (sh.steps, sh.hidden, sh.z_width());
        let zero = |n: usize| vec![T::ZERO; n];
        let parts: Vec<Part<T>> = (0..layout.parts())
            .map(|q| {
                let (u0, hq) = layout.units(q);
                Part {
                    u0,
                    hq,
                    z: zero(ns * capacity * zw),
                    gates: zero(ns * capacity * 4 * hq),
                    c: zero(ns * capacity * hq),
                    tc: zero(ns * capacity * hq),
                    dh: zero(capacity * hq),
                    dc: zero(capacity * hq),
                    sq: T::ZERO,
                }
            })
            .collect();
        let h_block = capacity * parts.iter().map(|p| p.hq).max().unwrap_or(0);
        let np = parts.len();
        Self {
            capacity,
            pending: None,
            h_block,
            h: zero(2 * np * h_block),
            partial: zero(2 * np * capacity * nh),
            h_last: zero(capacity * nh),
            head_sq: T::ZERO,
            team: Team::new(parts.len()),
            parts,
            layout,
        }
    }

    /// The split.
    pub fn layout(&self) -> &SplitLayout {
        &self.layout
    }

    /// Σg² of the gradient the last [`SplitPass::backward`] wrote, for clipping by norm: the
    /// head's f32 sum and every part's (each taken by the member that just wrote its block,
    /// while it is in that core's cache), added in f64 in part order. Not finite when an
    /// entry is not, or when an f32 sum overflowed.
    pub fn grad_sum_sq(&self) -> f64 {
        self.parts
            .iter()
            .fold(self.head_sq.to_f64(), |s, p| s + p.sq.to_f64())
    }

    /// The team that runs the parts (one member per part), for the other passes of a batch.
    pub fn team(&mut self) -> &mut Team {
        &mut self.team
    }

    /// Forward pass over `batch` windows with parameters `params` in the split layout; the same
    /// equations and arguments as [`Lstm::forward`] (`x[(w·S + t)·I + i]`, `out[w·O + o]`). Every
    /// step's activations stay in the buffers for [`SplitPass::backward`].
    ///
    /// # Panics
    /// If `batch` exceeds the capacity or a slice is too short.
    pub fn forward(&mut self, params: &[T], x: &[T], batch: usize, out: &mut [T]) {
        let sh = self.layout.shape;
        let (ni, nh, no, ns) = (sh.input, sh.hidden, sh.output, sh.steps);
        let zw = sh.z_width();
        let cap = self.capacity;
        assert!(batch <= cap, "batch {batch} > capacity {cap}");
        assert!(params.len() == sh.n_params());
        assert!(x.len() >= batch * ns * ni && out.len() >= batch * no);
        self.pending = Some(batch);
        let layout = &self.layout;
        let hb = self.h_block;
        let np = self.parts.len();
        let isa = pcm_num::isa();
        for t in 0..ns {
            let (cur, prev) = step_buffers(&mut self.h, t);
            let mut items: Vec<(&mut Part<T>, &mut [T])> =
                self.parts.iter_mut().zip(cur.chunks_mut(hb)).collect();
            self.team.for_each_mut(&mut items, |q, (part, h_out)| {
                let (part, h_out) = (&mut **part, &mut **h_out);
                let hq = part.hq;
                let g4q = 4 * hq;
                // This part's Z_t: x_t, then every part's h_{t−1}.
                let z = &mut part.z[t * cap * zw..t * cap * zw + batch * zw];
                for w in 0..batch {
                    let row = &mut z[w * zw..(w + 1) * zw];
                    row[..ni].copy_from_slice(&x[(w * ns + t) * ni..(w * ns + t + 1) * ni]);
                    if t > 0 {
                        for p in 0..np {
                            let (u0, hp) = layout.units(p);
                            row[ni + u0..ni + u0 + hp]
                                .copy_from_slice(&prev[p * hb + w * hp..p * hb + (w + 1) * hp]);
                        }
                    }
                }
                let off = layout.block_offset(q);
                let wq = &params[off..off + zw * g4q];
                let bias = &params[off + zw * g4q..off + (zw + 1) * g4q];
                let gates = &mut part.gates[t * cap * g4q..t * cap * g4q + batch * g4q];
                // A_t[:, U_q] = Z_t · Wt_q; at t = 0 only the input rows (h_{−1} = 0).
                let (za, wa) = if t == 0 {
                    (
                        View::with_stride(&*z, batch, ni, zw),
                        View::new(&wq[..ni * g4q], ni, g4q),
                    )
                } else {
                    (View::new(&*z, batch, zw), View::new(wq, zw, g4q))
                };
                gemm(
                    T::ONE,
                    za,
                    wa,
                    T::ZERO,
                    ViewMut::new(gates, batch, g4q),
                    Par::Seq,
                );
                // The cell's element-wise loops, compiled for the widest instruction set.
                let (c_before, c_now) = part.c.split_at_mut(t * cap * hq);
                let c_prev = (t > 0).then(|| &c_before[(t - 1) * cap * hq..]);
                let tc = &mut part.tc[t * cap * hq..];
                pcm_num::dispatch(
                    isa,
                    #[inline(always)]
                    || {
                        for w in 0..batch {
                            let win = w * hq..(w + 1) * hq;
                            gates_and_cell(
                                &mut gates[w * g4q..(w + 1) * g4q],
                                bias,
                                c_prev.map(|c| &c[win.clone()]),
                                &mut c_now[win.clone()],
                                &mut tc[win.clone()],
                                &mut h_out[win],
                            );
                        }
                    },
                );
            });
        }
        // h_{S−1} into the standard layout, then the head: out = h_{S−1} · Vt + c.
        let last = ((ns - 1) % 2) * np * hb;
        for (q, part) in self.parts.iter().enumerate() {
            let (u0, hq) = (part.u0, part.hq);
            for w in 0..batch {
                let src = last + q * hb + w * hq;
                self.h_last[w * nh + u0..w * nh + u0 + hq].copy_from_slice(&self.h[src..src + hq]);
            }
        }
        let vt = &params[sh.off_v()..sh.off_c()];
        gemm(
            T::ONE,
            View::new(&self.h_last[..batch * nh], batch, nh),
            View::new(vt, nh, no),
            T::ZERO,
            ViewMut::new(&mut out[..batch * no], batch, no),
            Par::Seq,
        );
        for w in 0..batch {
            for (o, &cv) in out[w * no..(w + 1) * no]
                .iter_mut()
                .zip(&params[sh.off_c()..])
            {
                *o += cv;
            }
        }
    }

    /// Backpropagation through time for the last [`SplitPass::forward`]: given dL/dy in `dy`
    /// (`dy[w·O + o]`), **writes** dL/dθ into `grad` in the split layout (the equations of
    /// [`Lstm::backward`]; every entry is overwritten). It overwrites the forward pass's gates
    /// with their gradients, so each forward pass allows one backward pass.
    ///
    /// # Panics
    /// If a slice is too short, or if no forward pass ran since the last backward pass.
    pub fn backward(&mut self, params: &[T], dy: &[T], grad: &mut [T]) {
        let batch = self
            .pending
            .take()
            .expect("SplitPass::backward needs a forward pass since the last backward pass");
        let sh = self.layout.shape;
        let (ni, nh, no, ns) = (sh.input, sh.hidden, sh.output, sh.steps);
        let zw = sh.z_width();
        let cap = self.capacity;
        assert!(params.len() == sh.n_params() && grad.len() == sh.n_params());
        assert!(dy.len() >= batch * no);
        let vt = &params[sh.off_v()..sh.off_c()];
        // The head's gradients: dVt = h_{S−1}ᵀ dy, dc = Σ_w dy.
        let (g_lstm, g_head) = grad.split_at_mut(sh.off_v());
        let (g_vt, g_c) = g_head.split_at_mut(nh * no);
        gemm(
            T::ONE,
            View::new(&self.h_last[..batch * nh], batch, nh).t(),
            View::new(&dy[..batch * no], batch, no),
            T::ZERO,
            ViewMut::new(g_vt, nh, no),
            Par::Seq,
        );
        g_c.fill(T::ZERO);
        for w in 0..batch {
            for (gc, &d) in g_c.iter_mut().zip(&dy[w * no..(w + 1) * no]) {
                *gc += d;
            }
        }
        self.head_sq = sum_sq(g_vt) + sum_sq(g_c);
        // Each part's gradient block [dWt_q | db_q].
        let mut blocks: Vec<&mut [T]> = Vec::with_capacity(self.parts.len());
        let mut rest = g_lstm;
        for part in &self.parts {
            let (b, r) = rest.split_at_mut((zw + 1) * 4 * part.hq);
            blocks.push(b);
            rest = r;
        }
        let layout = &self.layout;
        let pb = cap * nh;
        let np = self.parts.len();
        let isa = pcm_num::isa();
        for t in (0..ns).rev() {
            let (cur, prev) = step_buffers(&mut self.partial, t);
            let mut items: Vec<(&mut Part<T>, &mut [T], &mut [T])> = self
                .parts
                .iter_mut()
                .zip(cur.chunks_mut(pb))
                .zip(blocks.iter_mut())
                .map(|((p, c), b)| (p, c, &mut **b))
                .collect();
            self.team
                .for_each_mut(&mut items, |q, (part, partial_out, g_block)| {
                    let (part, partial_out) = (&mut **part, &mut **partial_out);
                    let (u0, hq) = (part.u0, part.hq);
                    let g4q = 4 * hq;
                    let off = layout.block_offset(q);
                    let wq = &params[off..off + zw * g4q];
                    // dh_t of this part's units.
                    let dh = &mut part.dh[..batch * hq];
                    if t == ns - 1 {
                        // dh_{S−1} = dy · Vt[U_q, :]ᵀ; nothing flows back into c_{S−1} yet.
                        gemm(
                            T::ONE,
                            View::new(&dy[..batch * no], batch, no),
                            View::new(&vt[u0 * no..(u0 + hq) * no], hq, no).t(),
                            T::ZERO,
                            ViewMut::new(dh, batch, hq),
                            Par::Seq,
                        );
                        part.dc[..batch * hq].fill(T::ZERO);
                    } else {
                        for w in 0..batch {
                            let d = &mut dh[w * hq..(w + 1) * hq];
                            let src = w * nh + u0;
                            d.copy_from_slice(&prev[src..src + hq]);
                            for p in 1..np {
                                let s = p * pb + src;
                                for (a, &b) in d.iter_mut().zip(&prev[s..s + hq]) {
                                    *a += b;
                                }
                            }
                        }
                    }
                    let g_off = t * cap * g4q;
                    let c_off = t * cap * hq;
                    pcm_num::dispatch(
                        isa,
                        #[inline(always)]
                        || {
                            for w in 0..batch {
                                let cp = (t > 0).then(|| {
                                    let o = c_off - cap * hq + w * hq;
                                    &part.c[o..o + hq]
                                });
                                gate_grads(
                                    &mut part.gates[g_off + w * g4q..g_off + (w + 1) * g4q],
                                    &part.tc[c_off + w * hq..c_off + (w + 1) * hq],
                                    cp,
                                    &part.dh[w * hq..(w + 1) * hq],
                                    &mut part.dc[w * hq..(w + 1) * hq],
                                );
                            }
                        },
                    );
                    if t > 0 {
                        // This part's share of dh_{t−1}: da_t[:, U_q] · W_hh[:, U_q]ᵀ.
                        gemm(
                            T::ONE,
                            View::new(&part.gates[g_off..g_off + batch * g4q], batch, g4q),
                            View::new(&wq[ni * g4q..], nh, g4q).t(),
                            T::ZERO,
                            ViewMut::new(&mut partial_out[..batch * nh], batch, nh),
                            Par::Seq,
                        );
                        return;
                    }
                    // t = 0: this part's weight and bias gradients.
                    let (g_w, g_b) = g_block.split_at_mut(zw * g4q);
                    part_weight_grads(part, sh, cap, batch, g_w);
                    g_b.fill(T::ZERO);
                    for s in 0..ns {
                        let rows = &part.gates[s * cap * g4q..s * cap * g4q + batch * g4q];
                        for r in rows.chunks_exact(g4q) {
                            for (gb, &d) in g_b.iter_mut().zip(r) {
                                *gb += d;
                            }
                        }
                    }
                    part.sq = sum_sq(&g_block[..]);
                });
        }
    }
}

/// The two halves of a buffer that alternates between steps: step t writes half t mod 2 and
/// reads the other, which step t ∓ 1 wrote.
fn step_buffers<T>(buf: &mut [T], t: usize) -> (&mut [T], &[T]) {
    let (first, second) = buf.split_at_mut(buf.len() / 2);
    if t.is_multiple_of(2) {
        (first, second)
    } else {
        (second, first)
    }
}

/// dWt[:, U_q] = Σ_t Z_tᵀ da_t[:, U_q] into `g_w` ((I+H) × 4|U_q|, overwritten). A full batch
/// holds the rows of all steps contiguously: one product for the input rows (all steps) and one
/// for the hidden rows (steps 1..S; h_{−1} = 0 contributes nothing); a partial batch goes step
/// by step.
fn part_weight_grads<T: Float>(
    part: &Part<T>,
    sh: LstmShape,
    cap: usize,
    batch: usize,
    g_w: &mut [T],
) {
    let (ni, nh, ns, zw) = (sh.input, sh.hidden, sh.steps, sh.z_width());
    let g4q = 4 * part.hq;
    if batch == cap {
        let rows = ns * batch;
        let (g_in, g_hid) = g_w.split_at_mut(ni * g4q);
        gemm(
            T::ONE,
            View::with_stride(&part.z[..rows * zw], rows, ni, zw).t(),
            View::new(&part.gates[..rows * g4q], rows, g4q),
            T::ZERO,
            ViewMut::new(g_in, ni, g4q),
            Par::Seq,
        );
        if ns > 1 {
            let r1 = (ns - 1) * batch;
            gemm(
                T::ONE,
                View::with_stride(&part.z[batch * zw + ni..rows * zw], r1, nh, zw).t(),
                View::new(&part.gates[batch * g4q..rows * g4q], r1, g4q),
                T::ZERO,
                ViewMut::new(g_hid, nh, g4q),
                Par::Seq,
            );
        } else {
            g_hid.fill(T::ZERO);
        }
        return;
    }
    g_w.fill(T::ZERO);
    for t in 0..ns {
        let z = &part.z[t * cap * zw..t * cap * zw + batch * zw];
        let da = &part.gates[t * cap * g4q..t * cap * g4q + batch * g4q];
        let rows = if t == 0 { ni } else { zw };
        gemm(
            T::ONE,
            View::with_stride(z, batch, rows, zw).t(),
            View::new(da, batch, g4q),
            T::ONE,
            ViewMut::new(&mut g_w[..rows * g4q], rows, g4q),
            Par::Seq,
        );
    }
}

impl<T: Float> Lstm<T> {
    /// This model's parameters in `layout`'s split layout.
    pub fn to_split(&self, layout: &SplitLayout) -> Vec<T> {
        let mut v = vec![T::ZERO; self.params.len()];
        layout.pack(&self.params, &mut v);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn setup<T: Float>(hidden: usize, batch: usize) -> (Lstm<T>, Vec<T>, Vec<T>) {
        let shape = LstmShape {
            input: 5,
            hidden,
            output: 3,
            steps: 4,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let l = Lstm::<T>::init(shape, &mut rng);
        use rand::Rng;
        let x = (0..batch * 4 * 5)
            .map(|_| T::from_f64(rng.gen_range(-1.5..1.5)))
            .collect();
        let dy = (0..batch * 3)
            .map(|_| T::from_f64(rng.gen_range(-1.0..1.0)))
            .collect();
        (l, x, dy)
    }

    /// The reference: [`Lstm::forward`] and [`Lstm::backward`] on a training workspace, the
    /// passes with one part, checked against central differences in lstm.rs.
    fn reference(l: &Lstm<f64>, x: &[f64], dy: &[f64], batch: usize) -> (Vec<f64>, Vec<f64>) {
        let mut ws = crate::lstm::Workspace::new(&l.shape, batch, true);
        let mut out = vec![0.0; batch * 3];
        l.forward(x, batch, &mut ws, &mut out);
        let mut grad = vec![0.0; l.params.len()];
        l.backward(dy, &mut ws, &mut grad);
        (out, grad)
    }

    /// The backward pass overwrites the gates with their gradients, so a second one without a
    /// forward pass in between would use gradients as gates: it must refuse instead.
    #[test]
    #[should_panic(expected = "needs a forward pass since the last backward pass")]
    fn a_second_backward_pass_without_a_forward_pass_is_refused() {
        let (l, x, dy) = setup::<f64>(6, 3);
        let layout = SplitLayout::new(l.shape, 2);
        let params = l.to_split(&layout);
        let mut pass = SplitPass::new(layout, 3);
        let (mut out, mut grad) = (vec![0.0; 9], vec![0.0; params.len()]);
        pass.forward(&params, &x, 3, &mut out);
        pass.backward(&params, &dy, &mut grad);
        pass.backward(&params, &dy, &mut grad);
    }

    #[test]
    fn pack_and_unpack_are_inverse_and_one_part_is_the_standard_layout() {
        let (l, _, _) = setup(7, 1);
        for parts in [1, 2, 3, 7, 20] {
            let layout = SplitLayout::new(l.shape, parts);
            assert_eq!(layout.parts(), parts.min(7));
            let split = l.to_split(&layout);
            if parts == 1 {
                assert_eq!(split, l.params);
            } else {
                assert_ne!(split, l.params);
            }
            let mut back = vec![0.0; split.len()];
            layout.unpack(&split, &mut back);
            assert_eq!(back, l.params, "parts {parts}");
        }
    }

    #[test]
    fn f32_split_passes_give_the_same_bits_on_every_kernel_path() {
        use pcm_num::{with_kernel_path, KernelPath};
        // 37 units: parts and windows whose lengths leave remainders for every lane width.
        let batch = 6;
        let (l, x, dy) = setup::<f32>(37, batch);
        for parts in [1, 2] {
            let layout = SplitLayout::new(l.shape, parts);
            let params = l.to_split(&layout);
            let run = |path| {
                with_kernel_path(path, || {
                    let mut pass = SplitPass::<f32>::new(layout.clone(), batch);
                    let mut out = vec![0.0f32; batch * 3];
                    let mut grad = vec![0.0f32; params.len()];
                    pass.forward(&params, &x, batch, &mut out);
                    pass.backward(&params, &dy, &mut grad);
                    let bits = |v: &[f32]| v.iter().map(|a| a.to_bits()).collect::<Vec<_>>();
                    (bits(&out), bits(&grad), pass.grad_sum_sq().to_bits())
                })
            };
            let wide = run(KernelPath::Auto);
            assert!(
                wide.1.iter().any(|&b| b != 0),
                "a zero gradient proves nothing"
            );
            for path in [KernelPath::Avx2, KernelPath::Fallback] {
                assert!(
                    run(path) == wide,
                    "P {parts}: {path:?} changed the bits of the training passes"
                );
            }
        }
    }

    #[test]
    fn split_passes_match_the_whole_model_passes_in_f64() {
        for (hidden, parts, batch, cap) in [(6, 2, 4, 4), (7, 3, 3, 5), (9, 4, 5, 5), (9, 2, 2, 5)]
        {
            let (l, x, dy) = setup(hidden, batch);
            let (out_ref, grad_ref) = reference(&l, &x, &dy, batch);
            let layout = SplitLayout::new(l.shape, parts);
            let params = l.to_split(&layout);
            let mut pass = SplitPass::<f64>::new(layout.clone(), cap);
            let mut out = vec![0.0; batch * 3];
            // Garbage in the gradient: backward overwrites every entry.
            let mut grad = vec![f64::NAN; params.len()];
            for _ in 0..2 {
                pass.forward(&params, &x, batch, &mut out);
                pass.backward(&params, &dy, &mut grad);
            }
            let mut g_std = vec![0.0; grad.len()];
            layout.unpack(&grad, &mut g_std);
            for (a, b) in out.iter().zip(&out_ref) {
                assert!(
                    (a - b).abs() <= 1e-12,
                    "H {hidden} P {parts}: out {a} vs {b}"
                );
            }
            for (k, (a, b)) in g_std.iter().zip(&grad_ref).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-12 * (1.0 + b.abs()),
                    "H {hidden} P {parts} batch {batch}/{cap}: grad[{k}] {a} vs {b}"
                );
            }
            // The clipping norm the parts sum is that of the gradient they wrote.
            let sq: f64 = grad_ref.iter().map(|g| g * g).sum();
            assert!(
                (pass.grad_sum_sq() - sq).abs() <= 1e-12 * sq,
                "H {hidden} P {parts}: Σg² {} vs {sq}",
                pass.grad_sum_sq()
            );
        }
    }
}
