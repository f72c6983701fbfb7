//! The surrogate as a [`Dynamics`] backend (one arm) and a [`BatchDynamics`] backend (B arms,
//! one batched forward pass per step).

use super::data::WINDOW;
use super::lstm::Workspace;
use super::model::{RawWindow, SurrogateModel};
use super::SurrogateError;
use pcm_core::{
    check_batch, check_finite, BatchDynamics, Dynamics, DynamicsError, Position, Pressures,
};
use std::path::Path;
use std::sync::Arc;

/// Settled positions already computed, keyed by the exact pressure bits (at most a few).
#[derive(Debug, Clone, Default)]
struct RestCache {
    entries: Vec<(Pressures, RawWindow)>,
}

const REST_CACHE_LEN: usize = 16;

impl RestCache {
    fn lookup(&self, p: &Pressures) -> Option<RawWindow> {
        let key = |q: &Pressures| q.map(f64::to_bits);
        self.entries
            .iter()
            .find(|(q, _)| key(q) == key(p))
            .map(|(_, x)| *x)
    }

    fn get(&mut self, model: &SurrogateModel, p: &Pressures, ws: &mut Workspace<f32>) -> RawWindow {
        if let Some(x) = self.lookup(p) {
            return x;
        }
        let x = model.settle(p, ws);
        if self.entries.len() >= REST_CACHE_LEN {
            self.entries.remove(0);
        }
        self.entries.push((*p, x));
        x
    }
}

/// Clamp a command to [0, p_max] after rejecting non-finite values.
fn clamp_command(c: &Pressures, p_max: f64) -> Result<Pressures, DynamicsError> {
    check_finite("command", c)?;
    Ok(c.map(|v| v.clamp(0.0, p_max)))
}

/// Advance a window state by one predicted position: rows shift up by one, the new last row
/// holds the prediction (its pressures are filled by the next command).
fn shift(state: &mut RawWindow, x_next: Position) {
    state.0.copy_within(1.., 0);
    state.1.copy_within(1.., 0);
    state.1[WINDOW - 1] = x_next;
}

/// The LSTM surrogate of one arm, keeping its own input window (rows k−3..k).
///
/// `step(u_k)` feeds rows k−3..k (the last with u_k and the current position x_k) and returns
/// the predicted x_{k+1}, which becomes the current position: open loop, as in an episode.
#[derive(Debug, Clone)]
pub struct Surrogate {
    model: Arc<SurrogateModel>,
    state: RawWindow,
    ws: Workspace<f32>,
    cache: RestCache,
    scratch: (Vec<f32>, Vec<f32>, Vec<Position>),
}

impl Surrogate {
    /// Wrap a model; the arm starts settled at zero pressure.
    pub fn new(model: SurrogateModel) -> Self {
        Self::from_shared(Arc::new(model))
    }

    /// Wrap a shared model; the arm starts settled at zero pressure.
    pub fn from_shared(model: Arc<SurrogateModel>) -> Self {
        let mut ws = model.workspace(1);
        let mut cache = RestCache::default();
        let p0 = [0.0; pcm_core::N_MUSCLES];
        let state = cache.get(&model, &p0, &mut ws);
        Self {
            state,
            model,
            ws,
            cache,
            scratch: Default::default(),
        }
    }

    /// Load `DIR/surrogate.safetensors` + `DIR/surrogate.json` (see [`super::io`]).
    ///
    /// # Errors
    /// Any [`SurrogateError`] of [`super::io::load`].
    pub fn load(dir: &Path) -> Result<Self, SurrogateError> {
        Ok(Self::new(super::io::load(dir)?))
    }

    /// Save the model to `DIR` (atomic writes; see [`super::io::save`]).
    ///
    /// # Errors
    /// [`SurrogateError::Io`] if a file cannot be written.
    pub fn save(&self, dir: &Path) -> Result<(), SurrogateError> {
        super::io::save(&self.model, dir)
    }

    /// The model.
    pub fn model(&self) -> &SurrogateModel {
        &self.model
    }

    /// The shared model (to build more arms without copying weights).
    pub fn shared_model(&self) -> Arc<SurrogateModel> {
        Arc::clone(&self.model)
    }

    /// The current (predicted) position x_k, mm.
    pub fn position(&self) -> Position {
        self.state.1[WINDOW - 1]
    }

    /// Replace the history: `u[j]`, `x[j]` are rows k−3..k−1 and `x_now` is x_k.
    pub fn set_history(
        &mut self,
        u: &[Pressures; WINDOW - 1],
        x: &[Position; WINDOW - 1],
        x_now: Position,
    ) {
        self.state.0[..WINDOW - 1].copy_from_slice(u);
        self.state.1[..WINDOW - 1].copy_from_slice(x);
        self.state.1[WINDOW - 1] = x_now;
    }

    /// A batch of `n` arms sharing this model, each settled at zero pressure.
    pub fn batch(&self, n: usize) -> SurrogateBatch {
        SurrogateBatch::new(Arc::clone(&self.model), n)
    }
}

impl Dynamics for Surrogate {
    fn dt(&self) -> f64 {
        self.model.meta.dt_s
    }

    fn p_max(&self) -> f64 {
        self.model.meta.p_max_kpa
    }

    /// Settle at `pressures` (clamped to [0, p_max]); the seed is ignored (no noise).
    fn reset(&mut self, pressures: &Pressures, _seed: u64) -> Result<Position, DynamicsError> {
        let p = clamp_command(pressures, self.p_max())?;
        self.state = self.cache.get(&self.model, &p, &mut self.ws);
        Ok(self.state.1[WINDOW - 1])
    }

    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError> {
        let u = clamp_command(command, self.p_max())?;
        self.state.0[WINDOW - 1] = u;
        let (inputs, out, res) = &mut self.scratch;
        self.model.predict(
            std::slice::from_ref(&self.state),
            &mut self.ws,
            inputs,
            out,
            res,
        );
        let x = res[0];
        shift(&mut self.state, x);
        Ok(x)
    }
}

/// Arms per worker below which a batch is not split across threads.
const PAR_MIN_ARMS: usize = 8;

/// Buffers of one worker of a batched step.
#[derive(Debug, Clone)]
struct Part {
    ws: Workspace<f32>,
    scratch: (Vec<f32>, Vec<f32>, Vec<Position>),
}

/// B surrogate arms stepped together: one forward pass of B windows per step (one matrix product
/// per LSTM time step for the whole batch, no allocation per step). Batches of ≥ 16 arms
/// are split into contiguous blocks of arms evaluated on rayon's threads, one product per block.
#[derive(Debug, Clone)]
pub struct SurrogateBatch {
    model: Arc<SurrogateModel>,
    states: Vec<RawWindow>,
    parts: Vec<Part>,
    block: usize,
    cache: RestCache,
}

impl SurrogateBatch {
    /// `n` arms of `model`, each settled at zero pressure.
    pub fn new(model: Arc<SurrogateModel>, n: usize) -> Self {
        let mut ws1 = model.workspace(1);
        let mut cache = RestCache::default();
        let p0 = [0.0; pcm_core::N_MUSCLES];
        let s0 = cache.get(&model, &p0, &mut ws1);
        let workers = (n / PAR_MIN_ARMS).clamp(1, rayon::current_num_threads().max(1));
        let block = n.div_ceil(workers).max(1);
        let parts = (0..workers)
            .map(|_| Part {
                ws: model.workspace(block),
                scratch: Default::default(),
            })
            .collect();
        Self {
            states: vec![s0; n],
            parts,
            block,
            model,
            cache,
        }
    }

    /// The model.
    pub fn model(&self) -> &SurrogateModel {
        &self.model
    }

    /// Current position of arm `arm`.
    ///
    /// # Errors
    /// [`DynamicsError::ArmIndex`] if `arm` is out of range.
    pub fn position(&self, arm: usize) -> Result<Position, DynamicsError> {
        self.states
            .get(arm)
            .map(|s| s.1[WINDOW - 1])
            .ok_or(DynamicsError::ArmIndex {
                index: arm,
                len: self.states.len(),
            })
    }

    /// Replace the history of arm `arm` (see [`Surrogate::set_history`]).
    ///
    /// # Errors
    /// [`DynamicsError::ArmIndex`] if `arm` is out of range.
    pub fn set_history(
        &mut self,
        arm: usize,
        u: &[Pressures; WINDOW - 1],
        x: &[Position; WINDOW - 1],
        x_now: Position,
    ) -> Result<(), DynamicsError> {
        let len = self.states.len();
        let s = self
            .states
            .get_mut(arm)
            .ok_or(DynamicsError::ArmIndex { index: arm, len })?;
        s.0[..WINDOW - 1].copy_from_slice(u);
        s.1[..WINDOW - 1].copy_from_slice(x);
        s.1[WINDOW - 1] = x_now;
        Ok(())
    }
}

impl BatchDynamics for SurrogateBatch {
    fn len(&self) -> usize {
        self.states.len()
    }

    fn dt(&self) -> f64 {
        self.model.meta.dt_s
    }

    fn p_max(&self) -> f64 {
        self.model.meta.p_max_kpa
    }

    /// As [`Surrogate`]'s reset: settle at `pressures`; the seed is ignored.
    fn reset_arm(
        &mut self,
        arm: usize,
        pressures: &Pressures,
        _seed: u64,
    ) -> Result<Position, DynamicsError> {
        let len = self.states.len();
        if arm >= len {
            return Err(DynamicsError::ArmIndex { index: arm, len });
        }
        let p = clamp_command(pressures, self.p_max())?;
        let state = match self.cache.lookup(&p) {
            Some(s) => s,
            None => {
                let mut ws1 = self.model.workspace(1);
                self.cache.get(&self.model, &p, &mut ws1)
            }
        };
        self.states[arm] = state;
        Ok(state.1[WINDOW - 1])
    }

    fn step_all(
        &mut self,
        commands: &[Pressures],
        positions: &mut [Position],
    ) -> Result<(), DynamicsError> {
        check_batch(self.states.len(), commands.len(), positions.len())?;
        let p_max = self.p_max();
        // Validate every command before touching any state.
        for c in commands {
            check_finite("command", c)?;
        }
        for (s, c) in self.states.iter_mut().zip(commands) {
            s.0[WINDOW - 1] = c.map(|v| v.clamp(0.0, p_max));
        }
        let model = &*self.model;
        let run = |(states, part): (&mut [RawWindow], &mut Part)| {
            let (inputs, out, res) = &mut part.scratch;
            model.predict(states, &mut part.ws, inputs, out, res);
            for (s, &x) in states.iter_mut().zip(res.iter()) {
                shift(s, x);
            }
        };
        if self.parts.len() > 1 {
            use rayon::prelude::*;
            self.states
                .par_chunks_mut(self.block)
                .zip(self.parts.par_iter_mut())
                .for_each(run);
        } else if let Some(part) = self.parts.first_mut() {
            run((&mut self.states[..], part));
        }
        for (s, p) in self.states.iter().zip(positions.iter_mut()) {
            *p = s.1[WINDOW - 1];
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Variant;

    /// The real network size (H = 200) for batch sizes around the thread split (batches of
    /// ≥ 2·PAR_MIN_ARMS arms are split in blocks when rayon has several threads) and the
    /// 5- and 6-row tiles of the product: every arm of a batch follows the same arm stepped alone.
    #[test]
    fn batches_around_the_block_split_match_single_arms() {
        let m = Arc::new(SurrogateModel::untrained(Variant::Narx, 200, 5));
        let single = Surrogate::from_shared(Arc::clone(&m));
        for n in [
            PAR_MIN_ARMS - 1,
            2 * PAR_MIN_ARMS - 1,
            2 * PAR_MIN_ARMS,
            2 * PAR_MIN_ARMS + 1,
            33,
        ] {
            let mut batch = SurrogateBatch::new(Arc::clone(&m), n);
            let mut arms: Vec<Surrogate> = (0..n).map(|_| single.clone()).collect();
            let mut pos = vec![[0.0; 3]; n];
            for k in 0..4 {
                let cmds: Vec<Pressures> = (0..n)
                    .map(|i| std::array::from_fn(|j| ((i * 37 + j * 11 + k * 53) % 600) as f64))
                    .collect();
                batch.step_all(&cmds, &mut pos).unwrap();
                for (i, arm) in arms.iter_mut().enumerate() {
                    let s = arm.step(&cmds[i]).unwrap();
                    for a in 0..3 {
                        assert!(
                            (s[a] - pos[i][a]).abs() <= 1e-5 * (1.0 + s[a].abs()),
                            "B={n} arm {i} step {k}: {s:?} vs {:?}",
                            pos[i]
                        );
                    }
                }
            }
        }
    }
}
