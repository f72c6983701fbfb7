//! [`TwinBatch`]: B twins stepped together, the state laid out across arms.
//!
//! The arms are grouped [`LANES`] at a time; a group holds every state variable as one
//! [`F64x8`] (structure of arrays), so one pass of the control period's equations
//! ([`crate::Period::advance`], the same generic code the scalar [`Twin`] runs with `f64`)
//! steps eight arms in vector registers. Groups are stepped in parallel over rayon. The tip's
//! kinematics (a few `sin`/`cos` per step) and the camera noise (each arm's own generator,
//! seeded as the scalar twin's) run per arm with the scalar twin's functions.
//!
//! The crate is built for the target's baseline (SSE2 on x86-64: two `f64` lanes per
//! instruction). A group's step is also compiled with AVX2 + FMA and with AVX-512F enabled
//! (the same source; the compiler then uses four or eight lanes per instruction) through
//! [`pcm_num::dispatch`], at the instruction set [`pcm_num::isa`] picks on the calling thread
//! (so `PCM_NUM_FORCE_FALLBACK` and [`pcm_num::with_kernel_path`] cap it too). Rust never
//! contracts `a * b + c` into an FMA by itself and this code calls no `mul_add`, so every path
//! computes the same IEEE operations and gives the same bits.
//!
//! Every arm's result is bit for bit the scalar twin's stepped alone, whatever the batch size
//! and the number of threads (`tests/batch.rs`).

use crate::lanes::{F64x8, Real, LANES};
use crate::{measure, tip_of, ArmState, Twin, TwinConfig, TwinConfigError};
use pcm_core::{
    check_batch, check_finite, check_masked, BatchDynamics, Dynamics, DynamicsError, Position,
    Pressures, N_MUSCLES,
};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Groups of [`LANES`] arms per rayon task: batches of at most this many groups are stepped on
/// the calling thread.
const PAR_GROUPS: usize = 4;

/// [`LANES`] arms: the state across arms, and each arm's noise generator.
#[derive(Debug, Clone)]
struct Group {
    st: ArmState<F64x8>,
    rng: Vec<ChaCha8Rng>,
}

impl Group {
    /// Put one arm's state and generator into lane `l`.
    fn set_lane(&mut self, l: usize, st: &ArmState<f64>, rng: ChaCha8Rng) {
        for i in 0..N_MUSCLES {
            self.st.pressure[i].0[l] = st.pressure[i];
            self.st.prev_command[i].0[l] = st.prev_command[i];
            self.st.z[i].0[l] = st.z[i];
        }
        for sec in 0..2 {
            for k in 0..3 {
                self.st.q[sec][k].0[l] = st.q[sec][k];
            }
        }
        self.rng[l] = rng;
    }
}

/// B physics twins of one configuration, stepped together: structure-of-arrays state in groups
/// of [`LANES`] arms (vectorised), groups in parallel over rayon. Arm b behaves exactly as a
/// [`Twin`] of the same configuration that was reset and stepped alone with arm b's calls.
#[derive(Debug, Clone)]
pub struct TwinBatch {
    /// A scalar twin of the configuration: the constants, and the reset of one arm (boxed:
    /// the batch itself stays a few words).
    template: Box<Twin>,
    len: usize,
    groups: Vec<Group>,
}

impl TwinBatch {
    /// `n` twins of configuration `cfg`, each as [`Twin::new`] builds it (at rest).
    pub fn new(cfg: TwinConfig, n: usize) -> Result<Self, TwinConfigError> {
        Ok(Self::from_twin(&Twin::new(cfg)?, n))
    }

    /// `n` copies of `twin` (its configuration and its current state).
    pub fn from_twin(twin: &Twin, n: usize) -> Self {
        let mut batch = Self {
            template: Box::new(twin.clone()),
            len: n,
            groups: Vec::new(),
        };
        let (st, rng) = twin.state();
        let rest = ArmState::<F64x8>::rest(twin.period().mech.l0);
        batch.groups = (0..n.div_ceil(LANES))
            .map(|_| Group {
                st: rest,
                rng: vec![rng.clone(); LANES],
            })
            .collect();
        for arm in 0..n {
            batch.set_lane(arm, st, rng);
        }
        batch
    }

    /// The configuration of every arm.
    pub fn config(&self) -> &TwinConfig {
        self.template.config()
    }

    /// Actual muscle pressures of arm `arm` (kPa), as [`Twin::pressures`].
    pub fn pressures(&self, arm: usize) -> Option<Pressures> {
        (arm < self.len).then(|| {
            let (g, l) = (arm / LANES, arm % LANES);
            self.groups[g].st.pressure.map(|v| v.0[l])
        })
    }

    /// Noise-free tip of arm `arm` (mm), as [`Twin::true_tip`].
    pub fn true_tip(&self, arm: usize) -> Option<Position> {
        (arm < self.len).then(|| {
            let (g, l) = (arm / LANES, arm % LANES);
            let q = self.groups[g].st.q.map(|s| s.map(|v| v.0[l]));
            tip_of(&q, self.template.period().mech.d)
        })
    }

    fn set_lane(&mut self, arm: usize, st: &ArmState<f64>, rng: &ChaCha8Rng) {
        self.groups[arm / LANES].set_lane(arm % LANES, st, rng.clone());
    }

    /// Reset the arms of one group whose `mask` entry is set (`mask`, `pressures`, `seeds`,
    /// `out`: that group's rows, ≤ [`LANES`]); the pressures were checked finite.
    fn reset_group(
        template: &Twin,
        group: &mut Group,
        mask: &[bool],
        pressures: &[Pressures],
        seeds: &[u64],
        out: &mut [Position],
    ) {
        for (l, pos) in out.iter_mut().enumerate() {
            if mask[l] {
                let (st, rng, p) = template
                    .settled(&pressures[l], seeds[l])
                    .expect("pressures checked finite");
                group.set_lane(l, &st, rng);
                *pos = p;
            }
        }
    }

    /// One control period of one group; `cmds` and `out` hold its arms (≤ [`LANES`]). Inlined
    /// into each of [`pcm_num::dispatch`]'s instruction-set variants.
    #[inline(always)]
    fn step_group(template: &Twin, group: &mut Group, cmds: &[Pressures], out: &mut [Position]) {
        let p_max = template.config().p_max_kpa;
        let noise = template.config().noise_mm;
        // Lanes past the last arm keep a zero command (their results are not used).
        let mut cmd = [F64x8::splat(0.0); N_MUSCLES];
        for (l, c) in cmds.iter().enumerate() {
            for i in 0..N_MUSCLES {
                cmd[i].0[l] = c[i].clamp(0.0, p_max);
            }
        }
        let period = template.period();
        period.advance(&mut group.st, &cmd);
        for (l, (pos, rng)) in out.iter_mut().zip(&mut group.rng).enumerate() {
            let q = group.st.q.map(|s| s.map(|v| v.0[l]));
            *pos = measure(tip_of(&q, period.mech.d), noise, rng);
        }
    }
}

impl BatchDynamics for TwinBatch {
    fn len(&self) -> usize {
        self.len
    }

    fn dt(&self) -> f64 {
        self.template.dt()
    }

    fn p_max(&self) -> f64 {
        self.template.p_max()
    }

    /// Reset arm `arm` as [`Twin::reset`] (the scalar twin's reset, copied into the lane).
    fn reset_arm(
        &mut self,
        arm: usize,
        pressures: &Pressures,
        seed: u64,
    ) -> Result<Position, DynamicsError> {
        if arm >= self.len {
            return Err(DynamicsError::ArmIndex {
                index: arm,
                len: self.len,
            });
        }
        let (st, rng, pos) = self.template.settled(pressures, seed)?;
        self.groups[arm / LANES].set_lane(arm % LANES, &st, rng);
        Ok(pos)
    }

    /// Reset the masked arms as [`TwinBatch::reset_arm`] does one by one, the groups in
    /// parallel over rayon when there are more than a few. Non-finite pressures of a masked arm
    /// are rejected (the lowest such arm's error) before any arm is reset.
    fn reset_masked(
        &mut self,
        mask: &[bool],
        pressures: &[Pressures],
        seeds: &[u64],
        positions: &mut [Position],
    ) -> Result<(), DynamicsError> {
        check_masked(
            self.len,
            mask.len(),
            pressures.len(),
            seeds.len(),
            positions.len(),
        )?;
        for (m, p) in mask.iter().zip(pressures) {
            if *m {
                check_finite("initial pressures", p)?;
            }
        }
        let template = &*self.template;
        type Rows<'a> = (
            (((&'a mut Group, &'a [bool]), &'a [Pressures]), &'a [u64]),
            &'a mut [Position],
        );
        let reset = |((((g, m), p), s), out): Rows<'_>| {
            if m.iter().any(|m| *m) {
                Self::reset_group(template, g, m, p, s, out)
            }
        };
        if self.groups.len() <= PAR_GROUPS {
            self.groups
                .iter_mut()
                .zip(mask.chunks(LANES))
                .zip(pressures.chunks(LANES))
                .zip(seeds.chunks(LANES))
                .zip(positions.chunks_mut(LANES))
                .for_each(reset);
        } else {
            self.groups
                .par_iter_mut()
                .zip(mask.par_chunks(LANES))
                .zip(pressures.par_chunks(LANES))
                .zip(seeds.par_chunks(LANES))
                .zip(positions.par_chunks_mut(LANES))
                .with_min_len(PAR_GROUPS)
                .for_each(reset);
        }
        Ok(())
    }

    /// Step every arm. A command with NaN or ±∞ is rejected as [`Twin::step`] rejects it (the
    /// first such arm's error), and then no arm is stepped.
    fn step_all(
        &mut self,
        commands: &[Pressures],
        positions: &mut [Position],
    ) -> Result<(), DynamicsError> {
        check_batch(self.len, commands.len(), positions.len())?;
        for c in commands {
            check_finite("command", c)?;
        }
        let template = &self.template;
        // Detected once, on the calling thread: its KernelPath setting holds for the rayon
        // workers too.
        let isa = pcm_num::isa();
        if self.groups.len() <= PAR_GROUPS {
            self.groups
                .iter_mut()
                .zip(commands.chunks(LANES))
                .zip(positions.chunks_mut(LANES))
                .for_each(|((g, c), p)| {
                    pcm_num::dispatch(
                        isa,
                        #[inline(always)]
                        || Self::step_group(template, g, c, p),
                    )
                });
        } else {
            self.groups
                .par_iter_mut()
                .zip(commands.par_chunks(LANES))
                .zip(positions.par_chunks_mut(LANES))
                .with_min_len(PAR_GROUPS)
                .for_each(|((g, c), p)| {
                    pcm_num::dispatch(
                        isa,
                        #[inline(always)]
                        || Self::step_group(template, g, c, p),
                    )
                });
        }
        Ok(())
    }
}
