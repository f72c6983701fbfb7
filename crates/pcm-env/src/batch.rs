//! B copies of a single-arm backend stepped together: the generic [`BatchDynamics`] for any
//! cloneable [`Dynamics`] (the twin, hardware), in parallel chunks over rayon.

use pcm_core::{check_batch, BatchDynamics, Dynamics, DynamicsError, Position, Pressures};

/// Arms per rayon task in [`ParBatch::step_all`]: batches of at most twice this are stepped on the
/// calling thread (a twin step costs well under a microsecond, so small batches are not worth
/// the hand-off).
pub const PAR_CHUNK: usize = 16;

/// B independent copies of a single-arm backend (e.g. the twin), stepped in chunks of
/// [`PAR_CHUNK`] arms in parallel over rayon. The result does not depend on the number of
/// threads: every arm is stepped exactly as alone.
#[derive(Debug, Clone)]
pub struct ParBatch<D> {
    /// The arms.
    pub arms: Vec<D>,
}

impl<D: Dynamics + Clone> ParBatch<D> {
    /// `n` copies of `arm`.
    pub fn new(arm: D, n: usize) -> Self {
        Self { arms: vec![arm; n] }
    }
}

impl<D: Dynamics> BatchDynamics for ParBatch<D> {
    fn len(&self) -> usize {
        self.arms.len()
    }
    fn dt(&self) -> f64 {
        self.arms.first().map_or(0.1, |a| a.dt())
    }
    fn p_max(&self) -> f64 {
        self.arms.first().map_or(600.0, |a| a.p_max())
    }
    fn reset_arm(
        &mut self,
        arm: usize,
        pressures: &Pressures,
        seed: u64,
    ) -> Result<Position, DynamicsError> {
        let len = self.arms.len();
        self.arms
            .get_mut(arm)
            .ok_or(DynamicsError::ArmIndex { index: arm, len })?
            .reset(pressures, seed)
    }
    fn step_all(
        &mut self,
        commands: &[Pressures],
        positions: &mut [Position],
    ) -> Result<(), DynamicsError> {
        use rayon::prelude::*;
        check_batch(self.arms.len(), commands.len(), positions.len())?;
        let step_chunk = |((arms, cmds), pos): ((&mut [D], &[Pressures]), &mut [Position])| {
            for ((arm, c), p) in arms.iter_mut().zip(cmds).zip(pos.iter_mut()) {
                *p = arm.step(c)?;
            }
            Ok(())
        };
        if self.arms.len() <= 2 * PAR_CHUNK {
            return step_chunk(((&mut self.arms, commands), positions));
        }
        self.arms
            .par_chunks_mut(PAR_CHUNK)
            .zip(commands.par_chunks(PAR_CHUNK))
            .zip(positions.par_chunks_mut(PAR_CHUNK))
            .try_for_each(step_chunk)
    }
}
