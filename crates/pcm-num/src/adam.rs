//! The Adam optimiser over a flat parameter slice, and a step-decay learning-rate schedule.

use crate::{Float, NumError};
use serde::{Deserialize, Serialize};

/// Hyper-parameters of [`Adam`] (Kingma & Ba 2015; defaults are theirs, lr 1e-3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdamConfig {
    /// Learning rate α.
    pub lr: f64,
    /// Decay of the first-moment estimate β₁.
    pub beta1: f64,
    /// Decay of the second-moment estimate β₂.
    pub beta2: f64,
    /// ε added to √v̂ in the denominator.
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam over a parameter vector θ of fixed length n, with bias correction:
///
/// m ← β₁ m + (1 − β₁) g, v ← β₂ v + (1 − β₂) g², t ← t + 1,
/// θ ← θ − α · m̂ / (√v̂ + ε), m̂ = m / (1 − β₁ᵗ), v̂ = v / (1 − β₂ᵗ).
///
/// ```
/// use pcm_num::{Adam, AdamConfig};
/// // minimise (θ − 3)²
/// let mut theta = [0.0f64];
/// let mut opt = Adam::new(AdamConfig { lr: 0.1, ..AdamConfig::default() }, 1);
/// for _ in 0..500 {
///     let g = [2.0 * (theta[0] - 3.0)];
///     opt.step(&mut theta, &g).unwrap();
/// }
/// assert!((theta[0] - 3.0).abs() < 1e-2);
/// ```
#[derive(Debug, Clone)]
pub struct Adam<T> {
    cfg: AdamConfig,
    m: Vec<T>,
    v: Vec<T>,
    t: u64,
}

impl<T: Float> Adam<T> {
    /// An optimiser for `n` parameters, moments at zero.
    pub fn new(cfg: AdamConfig, n: usize) -> Self {
        Self {
            cfg,
            m: vec![T::ZERO; n],
            v: vec![T::ZERO; n],
            t: 0,
        }
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &AdamConfig {
        &self.cfg
    }

    /// The current learning rate α.
    pub fn lr(&self) -> f64 {
        self.cfg.lr
    }

    /// Change the learning rate (e.g. from a [`StepDecay`] schedule); moments are kept.
    pub fn set_lr(&mut self, lr: f64) {
        self.cfg.lr = lr;
    }

    /// Number of steps taken (t).
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// Number of parameters n.
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// True when the optimiser has no parameter.
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// Zero the moments and the step count.
    pub fn reset(&mut self) {
        self.m.fill(T::ZERO);
        self.v.fill(T::ZERO);
        self.t = 0;
    }

    /// One Adam update of `params` with gradient `grads` (both of length n).
    ///
    /// # Errors
    /// [`NumError::Length`] if a slice does not have the optimiser's length; nothing is changed.
    pub fn step(&mut self, params: &mut [T], grads: &[T]) -> Result<(), NumError> {
        let k = self.begin(params, grads)?;
        let isa = crate::isa();
        apply(params, grads, &mut self.m, &mut self.v, &k, isa);
        Ok(())
    }

    /// The same update as [`Adam::step`], with the vectors cut into contiguous parts of
    /// `part` elements (at least one) that rayon's pool updates in parallel. The update is
    /// element by element, so the result is bit for bit that of [`Adam::step`]; the
    /// instruction set is chosen once on the calling thread ([`crate::isa`]), so a
    /// [`crate::with_kernel_path`] there applies to every part.
    ///
    /// # Errors
    /// [`NumError::Length`] as [`Adam::step`]; nothing is changed.
    pub fn step_par(&mut self, params: &mut [T], grads: &[T], part: usize) -> Result<(), NumError> {
        use rayon::prelude::*;
        let k = self.begin(params, grads)?;
        let isa = crate::isa();
        let part = part.max(1);
        params
            .par_chunks_mut(part)
            .zip(grads.par_chunks(part))
            .zip(self.m.par_chunks_mut(part))
            .zip(self.v.par_chunks_mut(part))
            .for_each(|(((p, g), m), v)| apply(p, g, m, v, &k, isa));
        Ok(())
    }

    /// The same update as [`Adam::step`], cut into one contiguous range per member of `team`
    /// (member q updates elements ⌊q·n/T⌋ … ⌊(q+1)·n/T⌋ − 1 of n, T members): bit for bit that
    /// of [`Adam::step`]. A member whose range holds the parameters it computed the gradient
    /// of (split LSTM training) finds them in its own cache.
    ///
    /// # Errors
    /// [`NumError::Length`] as [`Adam::step`]; nothing is changed.
    pub fn step_team(
        &mut self,
        team: &mut crate::Team,
        params: &mut [T],
        grads: &[T],
    ) -> Result<(), NumError> {
        self.step_team_scaled(team, params, grads, T::ONE)
    }

    /// [`Adam::step_team`] on the gradient s·g: bit for bit [`crate::scale`]`(s, g)` followed
    /// by [`Adam::step_team`], without the pass over g that the scaling would take (gradient
    /// clipping by norm folded into the step). With s = 1 it is [`Adam::step_team`].
    ///
    /// # Errors
    /// [`NumError::Length`] as [`Adam::step`]; nothing is changed.
    pub fn step_team_scaled(
        &mut self,
        team: &mut crate::Team,
        params: &mut [T],
        grads: &[T],
        scale: T,
    ) -> Result<(), NumError> {
        let mut k = self.begin(params, grads)?;
        k.gs = scale;
        let isa = crate::isa();
        let members = team.threads();
        let n = params.len();
        let mut ranges = Vec::with_capacity(members);
        let (mut p, mut g, mut m, mut v) = (params, grads, &mut self.m[..], &mut self.v[..]);
        for q in 0..members {
            let len = (q + 1) * n / members - q * n / members;
            let (p0, p1) = p.split_at_mut(len);
            let (g0, g1) = g.split_at(len);
            let (m0, m1) = m.split_at_mut(len);
            let (v0, v1) = v.split_at_mut(len);
            ranges.push((p0, g0, m0, v0));
            (p, g, m, v) = (p1, g1, m1, v1);
        }
        team.for_each_mut(&mut ranges, |_, (p, g, m, v)| apply(p, g, m, v, &k, isa));
        Ok(())
    }

    /// Checks the lengths, counts the step and folds both bias corrections into the step
    /// size and ε: α m̂/(√v̂ + ε) = α_t m/(√v + ε_t), α_t = α √(1−β₂ᵗ)/(1−β₁ᵗ),
    /// ε_t = ε √(1−β₂ᵗ).
    fn begin(&mut self, params: &[T], grads: &[T]) -> Result<StepConsts<T>, NumError> {
        let n = self.m.len();
        if params.len() != n {
            return Err(NumError::Length {
                what: "Adam::step params",
                expected: n,
                got: params.len(),
            });
        }
        if grads.len() != n {
            return Err(NumError::Length {
                what: "Adam::step grads",
                expected: n,
                got: grads.len(),
            });
        }
        self.t += 1;
        let t = self.t as f64;
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let c2 = (1.0 - b2.powf(t)).sqrt();
        Ok(StepConsts {
            b1: T::from_f64(b1),
            b2: T::from_f64(b2),
            ob1: T::from_f64(1.0 - b1),
            ob2: T::from_f64(1.0 - b2),
            lr_t: T::from_f64(self.cfg.lr * c2 / (1.0 - b1.powf(t))),
            eps_t: T::from_f64(self.cfg.eps * c2),
            gs: T::ONE,
        })
    }
}

/// [`step_loop`] compiled for `isa` ([`crate::dispatch`]): wider lanes, the same bits.
fn apply<T: Float>(
    params: &mut [T],
    grads: &[T],
    m: &mut [T],
    v: &mut [T],
    k: &StepConsts<T>,
    isa: crate::Isa,
) {
    crate::dispatch(
        isa,
        #[inline(always)]
        || step_loop(params, grads, m, v, k),
    );
}

/// The per-step constants of [`Adam::step`]: β₁, β₂, 1 − β₁, 1 − β₂, α_t, ε_t and the
/// gradient's scale s (1 but in [`Adam::step_team_scaled`]; g·1 = g exactly).
struct StepConsts<T> {
    b1: T,
    b2: T,
    ob1: T,
    ob2: T,
    lr_t: T,
    eps_t: T,
    gs: T,
}

/// g ← s·g, m ← β₁m + (1 − β₁)g, v ← β₂v + (1 − β₂)g², θ ← θ − α_t m/(√v + ε_t), element by
/// element. Rust never fuses a product and a sum into one FMA, and √ and ÷ are correctly
/// rounded, so every instruction set gives the same bits.
#[inline(always)]
fn step_loop<T: Float>(params: &mut [T], grads: &[T], m: &mut [T], v: &mut [T], k: &StepConsts<T>) {
    for (((p, &g), m), v) in params.iter_mut().zip(grads).zip(m).zip(v) {
        let g = g * k.gs;
        // The new moments stay in registers. Written as `*m = …` and read back as `*m`, the
        // loop compiled to a store and a reload of the same 64 bytes, and on Zen 4 a 512-bit
        // store does not forward to the load that follows: the step ran 2.4× slower (79
        // against 33 µs at the surrogate's size, example `adam_rate`).
        let m_new = k.b1 * *m + k.ob1 * g;
        let v_new = k.b2 * *v + k.ob2 * g * g;
        *m = m_new;
        *v = v_new;
        *p -= k.lr_t * m_new / (v_new.sqrt() + k.eps_t);
    }
}

/// Step decay of the learning rate: lr(epoch) = initial · factor^⌊epoch / every⌋ (epochs from 0).
///
/// The paper's schedule is `StepDecay { initial: 0.1, factor: 0.5, every: 5 }`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepDecay {
    /// Learning rate of the first epochs.
    pub initial: f64,
    /// Multiplier applied every `every` epochs.
    pub factor: f64,
    /// Epochs between two decays (0 means never decay).
    pub every: usize,
}

impl StepDecay {
    /// The learning rate for `epoch` (0-based).
    pub fn lr(&self, epoch: usize) -> f64 {
        if self.every == 0 {
            return self.initial;
        }
        self.initial * self.factor.powi((epoch / self.every) as i32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_by_lr_times_sign() {
        // With bias correction the first step is ≈ α·sign(g).
        let mut p = [1.0f64, -1.0, 0.0];
        let mut opt = Adam::new(
            AdamConfig {
                lr: 0.01,
                ..AdamConfig::default()
            },
            3,
        );
        opt.step(&mut p, &[5.0, -0.1, 0.0]).unwrap();
        assert!((p[0] - 0.99).abs() < 1e-9);
        assert!((p[1] + 0.99).abs() < 1e-7);
        assert_eq!(p[2], 0.0);
        assert_eq!(opt.steps(), 1);
    }

    #[test]
    fn matches_textbook_formula_over_several_steps() {
        let cfg = AdamConfig {
            lr: 0.05,
            beta1: 0.8,
            beta2: 0.95,
            eps: 1e-6,
        };
        let mut p = [0.3f64];
        let mut opt = Adam::new(cfg, 1);
        let (mut m, mut v, mut q) = (0.0f64, 0.0f64, 0.3f64);
        for t in 1..=6 {
            let g = (q - 1.0) * 3.0 + t as f64 * 0.1;
            opt.step(&mut p, &[g]).unwrap();
            m = 0.8 * m + 0.2 * g;
            v = 0.95 * v + 0.05 * g * g;
            let mh = m / (1.0 - 0.8f64.powi(t));
            let vh = v / (1.0 - 0.95f64.powi(t));
            q -= 0.05 * mh / (vh.sqrt() + 1e-6);
            assert!((p[0] - q).abs() < 1e-9, "step {t}: {} vs {q}", p[0]);
        }
    }

    /// 1003 gradient values across many magnitudes: a tail that is not a multiple of the
    /// vector width.
    fn varied_grads() -> Vec<f64> {
        (0..1003usize)
            .map(|i| ((i as f64) * 0.37).sin() * 10f64.powi((i % 13) as i32 - 6))
            .collect()
    }

    #[test]
    fn every_kernel_path_takes_the_same_steps() {
        let g = varied_grads();
        fn run<T: Float>(g: &[f64], path: crate::KernelPath) -> Vec<T> {
            crate::with_kernel_path(path, || {
                let mut p: Vec<T> = g.iter().map(|&x| T::from_f64(x * 0.5)).collect();
                let mut opt = Adam::<T>::new(AdamConfig::default(), g.len());
                for t in 0..5 {
                    let gt: Vec<T> = g
                        .iter()
                        .map(|&x| T::from_f64(x * (1.0 + t as f64)))
                        .collect();
                    opt.step(&mut p, &gt).unwrap();
                }
                p
            })
        }
        // f32 → f64 is exact and one-to-one, so equal f64 bits mean equal f32 bits.
        fn same_bits<T: Float>(g: &[f64]) -> bool {
            let a = run::<T>(g, crate::KernelPath::Auto);
            let b = run::<T>(g, crate::KernelPath::Fallback);
            a.iter()
                .zip(&b)
                .all(|(x, y)| x.to_f64().to_bits() == y.to_f64().to_bits())
        }
        assert!(same_bits::<f32>(&g));
        assert!(same_bits::<f64>(&g));
    }

    #[test]
    fn parallel_steps_are_the_serial_steps() {
        // Parts that do not divide the length, one part, and parts of one element.
        let g: Vec<f32> = varied_grads().iter().map(|&x| x as f32).collect();
        let n = g.len();
        // part: None = serial; (part, false) = rayon, (members, true) = a team of that many.
        let run = |part: Option<(usize, bool)>| {
            let mut p: Vec<f32> = g.iter().map(|&x| x * 0.5).collect();
            let mut opt = Adam::<f32>::new(AdamConfig::default(), n);
            for t in 0..5 {
                let gt: Vec<f32> = g.iter().map(|&x| x * (1.0 + t as f32)).collect();
                match part {
                    Some((part, false)) => opt.step_par(&mut p, &gt, part).unwrap(),
                    Some((members, true)) => {
                        let mut team = crate::Team::new(members);
                        opt.step_team(&mut team, &mut p, &gt).unwrap()
                    }
                    None => opt.step(&mut p, &gt).unwrap(),
                }
            }
            (p, opt.steps())
        };
        let (serial, steps) = run(None);
        assert_eq!(steps, 5);
        for part in [0, 1, 3, 64, 100, 1003, 5000] {
            for on_team in [false, true] {
                if on_team && !(1..=3).contains(&part) {
                    continue;
                }
                let (par, steps) = run(Some((part, on_team)));
                assert_eq!(steps, 5, "part {part}");
                let same = serial
                    .iter()
                    .zip(&par)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(
                    same,
                    "part {part} (team {on_team}): the parallel step changed a parameter's bits"
                );
            }
        }
        let mut opt = Adam::<f32>::new(AdamConfig::default(), 2);
        let mut p = [1.0f32, 2.0];
        assert!(opt.step_par(&mut p, &[1.0], 1).is_err());
        assert!(opt
            .step_team(&mut crate::Team::new(2), &mut p, &[1.0])
            .is_err());
        assert_eq!((p, opt.steps()), ([1.0, 2.0], 0));
    }

    #[test]
    fn a_scaled_team_step_is_the_scaled_gradient_then_the_step() {
        let g: Vec<f32> = varied_grads().iter().map(|&x| x as f32).collect();
        let n = g.len();
        let mut team = crate::Team::new(2);
        for s in [1.0f32, 0.37, 1e-3] {
            let (mut want, mut got) = (vec![0.25f32; n], vec![0.25f32; n]);
            let mut a = Adam::<f32>::new(AdamConfig::default(), n);
            let mut b = Adam::<f32>::new(AdamConfig::default(), n);
            for t in 0..4 {
                let mut gt: Vec<f32> = g.iter().map(|&x| x * (1.0 + t as f32)).collect();
                b.step_team_scaled(&mut team, &mut got, &gt, s).unwrap();
                crate::scale(s, &mut gt);
                a.step(&mut want, &gt).unwrap();
            }
            assert!(
                want.iter()
                    .zip(&got)
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "s = {s}: the folded scale changed a parameter's bits"
            );
            if s != 1.0 {
                let mut c = vec![0.25f32; n];
                let mut o = Adam::<f32>::new(AdamConfig::default(), n);
                o.step(&mut c, &g).unwrap();
                let mut d = vec![0.25f32; n];
                Adam::<f32>::new(AdamConfig::default(), n)
                    .step_team_scaled(&mut team, &mut d, &g, s)
                    .unwrap();
                assert!(c != d, "s = {s} must change the step");
            }
        }
    }

    #[test]
    fn wrong_lengths_are_errors_and_change_nothing() {
        let mut opt = Adam::<f32>::new(AdamConfig::default(), 2);
        let mut p = [1.0f32, 2.0];
        let e = opt.step(&mut p, &[1.0]).unwrap_err();
        assert_eq!(
            e,
            NumError::Length {
                what: "Adam::step grads",
                expected: 2,
                got: 1
            }
        );
        assert!(opt.step(&mut p[..1], &[1.0]).is_err());
        assert_eq!(p, [1.0, 2.0]);
        assert_eq!(opt.steps(), 0);
    }

    #[test]
    fn step_decay_matches_paper_schedule() {
        let s = StepDecay {
            initial: 0.1,
            factor: 0.5,
            every: 5,
        };
        assert_eq!(s.lr(0), 0.1);
        assert_eq!(s.lr(4), 0.1);
        assert_eq!(s.lr(5), 0.05);
        assert!((s.lr(29) - 0.1 / 32.0).abs() < 1e-15);
        assert_eq!(StepDecay { every: 0, ..s }.lr(100), 0.1);
    }

    #[test]
    fn config_toml_style_defaults() {
        let c: AdamConfig = serde_json::from_str(r#"{"lr": 0.1}"#).unwrap();
        assert_eq!(c.lr, 0.1);
        assert_eq!(c.beta2, 0.999);
        assert!(serde_json::from_str::<AdamConfig>(r#"{"lr": 0.1, "bogus": 1}"#).is_err());
    }
}
