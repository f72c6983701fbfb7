//! Batched rollouts of the policy in a [`VecEnv`] and their conversion into training samples.
//!
//! One [`VecEnv`] of B arms, all on the same task, gives B trajectories of the fixed horizon H in
//! H batched steps: at every step the policy runs once on the B observations (one forward pass of
//! B rows). Trajectory-major storage: row `b·H + t` is arm b at step t.

use crate::baseline::LinearBaseline;
use crate::meta::Samples;
use crate::policy::GaussianMlp;
use crate::returns::{discounted_returns, gae, AdvantageNorm};
use crate::MamlError;
use pcm_core::{BatchDynamics, Position};
use pcm_env::VecEnv;
use pcm_num::Float;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// How actions are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionMode {
    /// Sample a ~ N(μ, σ²) with the given seed.
    Sample(u64),
    /// Antithetic (mirrored) sampling with the given seed: arms 2i and 2i + 1 take opposite
    /// noise at every step, a_{2i} = μ_{2i} + σ ⊙ ε and a_{2i+1} = μ_{2i+1} − σ ⊙ ε. Each action
    /// is still distributed as N(μ, σ²), so the policy gradient stays unbiased; the pair's
    /// shared ε cancels the terms of the return that are even in ε from the estimate (a
    /// variance reduction, as in antithetic evolution strategies). An odd last arm samples
    /// on its own.
    Antithetic(u64),
    /// The mean action μ (deterministic evaluation).
    Mean,
}

/// B trajectories of horizon H.
#[derive(Debug, Clone)]
pub struct Rollout {
    /// Number of trajectories B.
    pub n_traj: usize,
    /// Horizon H.
    pub horizon: usize,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Observations before each step, (B·H) × obs_dim.
    pub obs: Vec<f64>,
    /// Actions taken (unclipped policy outputs), (B·H) × act_dim.
    pub actions: Vec<f64>,
    /// Rewards, B·H.
    pub rewards: Vec<f64>,
    /// Measured tip positions after each step, B·H.
    pub positions: Vec<Position>,
    /// Commanded pressures after each step (kPa), B·H.
    pub commands: Vec<pcm_core::Pressures>,
    /// Commanded pressures after each trajectory's reset, before its first step (kPa), B.
    pub start_commands: Vec<pcm_core::Pressures>,
    /// Target of each trajectory, B.
    pub targets: Vec<Position>,
    /// Δu_max of the environment (kPa per unit action).
    pub delta_u_max_kpa: f64,
    /// p_max of the arm (kPa): commands are clamped to [0, p_max].
    pub p_max_kpa: f64,
}

/// splitmix64 finaliser: a well-mixed 64-bit value from `x`.
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A seed derived from a base seed and a path of indices (iteration, task, phase, …), so that
/// every random stream of a run depends only on the run's seed and its position in the run.
pub fn derive_seed(seed: u64, path: &[u64]) -> u64 {
    path.iter()
        .fold(mix64(seed), |acc, &p| mix64(acc ^ mix64(p)))
}

impl Rollout {
    /// Mean undiscounted return per trajectory.
    pub fn mean_return(&self) -> f64 {
        if self.n_traj == 0 {
            return 0.0;
        }
        self.rewards.iter().sum::<f64>() / self.n_traj as f64
    }

    /// Final tip error x_H − x* of trajectory `b` (mm).
    pub fn final_error(&self, b: usize) -> [f64; 3] {
        let p = self.positions[b * self.horizon + self.horizon - 1];
        let t = self.targets[b];
        [p[0] - t[0], p[1] - t[1], p[2] - t[2]]
    }

    /// The trajectories of several rollouts (same horizon and sizes) as one batch, in order:
    /// e.g. single-arm episodes run one after another on a real arm. `None` for no parts.
    pub fn concat(parts: &[Rollout]) -> Option<Rollout> {
        let first = parts.first()?;
        let mut all = Rollout {
            n_traj: 0,
            horizon: first.horizon,
            obs_dim: first.obs_dim,
            act_dim: first.act_dim,
            obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            positions: Vec::new(),
            commands: Vec::new(),
            start_commands: Vec::new(),
            targets: Vec::new(),
            delta_u_max_kpa: first.delta_u_max_kpa,
            p_max_kpa: first.p_max_kpa,
        };
        for p in parts {
            all.n_traj += p.n_traj;
            all.obs.extend(&p.obs);
            all.actions.extend(&p.actions);
            all.rewards.extend(&p.rewards);
            all.positions.extend(&p.positions);
            all.commands.extend(&p.commands);
            all.start_commands.extend(&p.start_commands);
            all.targets.extend(&p.targets);
        }
        Some(all)
    }

    /// The commanded pressure u of sample n = b·H + t before its step (kPa): the reset's
    /// command at t = 0, else the command after step t − 1.
    pub fn command_before(&self, n: usize) -> pcm_core::Pressures {
        let (b, t) = (n / self.horizon, n % self.horizon);
        if t == 0 {
            self.start_commands[b]
        } else {
            self.commands[n - 1]
        }
    }

    /// How far each mean action `mu` (N × 6, the policy's means at this rollout's
    /// observations) reaches past what the arm can apply, in action units: with u the
    /// command before the step,
    ///
    /// ```text
    /// lo = max(−1, −u/Δu_max),  hi = min(1, (p_max − u)/Δu_max),  s = μ − clamp(μ, lo, hi)
    /// ```
    ///
    /// The step applies u + Δu_max·clamp(μ, lo, hi) for any μ (the action clip and the pressure
    /// clamp of SPEC §6), so a mean with s ≠ 0 sits in a dead zone: small changes of it change
    /// nothing, and exploration noise smaller than |s| never reaches the applied pressure.
    pub fn mean_saturation<T: Float>(&self, mu: &[T]) -> Vec<T> {
        let k = self.act_dim;
        let du = self.delta_u_max_kpa;
        let mut s = vec![T::ZERO; mu.len()];
        for (n, (sn, mn)) in s.chunks_mut(k).zip(mu.chunks(k)).enumerate() {
            let u = self.command_before(n);
            for j in 0..k {
                let lo = f64::max(-1.0, -u[j] / du);
                let hi = f64::min(1.0, (self.p_max_kpa - u[j]) / du);
                let m = mn[j].to_f64();
                sn[j] = T::from_f64(m - m.clamp(lo, hi.max(lo)));
            }
        }
        s
    }

    /// The same trajectories with every reward recomputed from the measured position after
    /// the step and the trajectory's target: r_t = `kind`(x_t, x*) at `scale_mm`.
    pub fn with_reward(&self, kind: pcm_env::RewardKind, scale_mm: f64) -> Rollout {
        let mut r = self.clone();
        for (i, rew) in r.rewards.iter_mut().enumerate() {
            *rew = kind.eval(
                &self.positions[i],
                &self.targets[i / self.horizon],
                scale_mm,
            );
        }
        r
    }

    /// Training samples: discounted returns (γ), the linear baseline fitted on them, GAE(λ)
    /// advantages normalised to zero mean and unit variance.
    pub fn to_samples<T: Float>(
        &self,
        gamma: f64,
        lambda: f64,
        norm: AdvantageNorm,
    ) -> Result<Samples<T>, MamlError> {
        let ret = discounted_returns(&self.rewards, self.horizon, gamma);
        let base = LinearBaseline::fit(&self.obs, &ret, self.obs_dim, self.horizon)?;
        let values = base.predict(&self.obs);
        let mut adv = gae(&self.rewards, &values, self.horizon, gamma, lambda);
        norm.apply(&mut adv, self.horizon);
        if !adv.iter().all(|a| a.is_finite()) {
            return Err(MamlError::NonFinite("advantages".into()));
        }
        let cv = |v: &[f64]| v.iter().map(|&x| T::from_f64(x)).collect::<Vec<T>>();
        Ok(Samples {
            n: self.n_traj * self.horizon,
            obs: cv(&self.obs),
            actions: cv(&self.actions),
            adv: cv(&adv),
        })
    }
}

/// Run one episode on every arm of `env` with `pol`: reset all arms (arm b with seed
/// `env_seed + b`), then H batched steps.
pub fn rollout<B: BatchDynamics, T: Float>(
    env: &mut VecEnv<B>,
    pol: &GaussianMlp<T>,
    env_seed: u64,
    mode: ActionMode,
) -> Result<Rollout, MamlError> {
    let nb = env.len();
    let d = env.obs_dim();
    let k = pol.arch().act_dim;
    let h = env.config().horizon;
    if d != pol.arch().obs_dim {
        return Err(MamlError::Shape {
            what: "environment observation size vs policy input",
            expected: pol.arch().obs_dim,
            got: d,
        });
    }
    if k != pcm_env::ACTION_DIM {
        return Err(MamlError::Shape {
            what: "policy action size vs environment",
            expected: pcm_env::ACTION_DIM,
            got: k,
        });
    }
    let env_err = MamlError::Env;
    let mut rng = match mode {
        ActionMode::Sample(s) | ActionMode::Antithetic(s) => Some(ChaCha8Rng::seed_from_u64(s)),
        ActionMode::Mean => None,
    };
    let mirrored = matches!(mode, ActionMode::Antithetic(_));
    let mut ob = vec![0.0; nb * d];
    let mut rew = vec![0.0; nb];
    env.reset_all(Some(env_seed), &mut ob).map_err(env_err)?;
    let mut out = Rollout {
        start_commands: env.commands().to_vec(),
        delta_u_max_kpa: env.config().delta_u_max_kpa,
        p_max_kpa: env.dynamics().p_max(),
        n_traj: nb,
        horizon: h,
        obs_dim: d,
        act_dim: k,
        obs: vec![0.0; nb * h * d],
        actions: vec![0.0; nb * h * k],
        rewards: vec![0.0; nb * h],
        positions: vec![[0.0; 3]; nb * h],
        commands: vec![[0.0; 6]; nb * h],
        targets: env.targets().to_vec(),
    };
    let mut obs_t: Vec<T> = vec![T::ZERO; nb * d];
    let mut act = vec![0.0; nb * k];
    for t in 0..h {
        for (o, &x) in obs_t.iter_mut().zip(&ob) {
            *o = T::from_f64(x);
        }
        let fwd = pol.forward(&obs_t, nb)?;
        let mut a_t = match rng.as_mut() {
            Some(r) => pol.sample(&fwd, r),
            None => fwd.mu.clone(),
        };
        if mirrored {
            // a_{2i+1} = μ_{2i+1} − (a_{2i} − μ_{2i}): the pair's noise σ ⊙ ε, negated.
            for pair in 0..nb / 2 {
                let (e, o) = (2 * pair * k, (2 * pair + 1) * k);
                for j in 0..k {
                    a_t[o + j] = fwd.mu[o + j] - (a_t[e + j] - fwd.mu[e + j]);
                }
            }
        }
        for (a, &x) in act.iter_mut().zip(&a_t) {
            *a = x.to_f64();
        }
        if !act.iter().all(|a| a.is_finite()) {
            return Err(MamlError::NonFinite("policy action".into()));
        }
        for b in 0..nb {
            let row = b * h + t;
            out.obs[row * d..(row + 1) * d].copy_from_slice(&ob[b * d..(b + 1) * d]);
            out.actions[row * k..(row + 1) * k].copy_from_slice(&act[b * k..(b + 1) * k]);
        }
        env.step_into(&act, &mut ob, &mut rew).map_err(env_err)?;
        for b in 0..nb {
            out.rewards[b * h + t] = rew[b];
            out.positions[b * h + t] = env.positions()[b];
            out.commands[b * h + t] = env.commands()[b];
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pcm_env::ParBatch;
    use pcm_twin::Twin;

    /// A 6 → 4 → 6 policy, log-std −1, seed 3.
    fn tiny_policy() -> GaussianMlp<f64> {
        GaussianMlp::<f64>::init(
            crate::Arch {
                obs_dim: 6,
                hidden: vec![4],
                act_dim: 6,
            },
            -1.0,
            3,
        )
        .unwrap()
    }

    #[test]
    fn mean_saturation_is_how_far_a_mean_reaches_past_what_the_arm_applies() {
        // One trajectory of two steps, Δu_max = 100 kPa, p_max = 600 kPa.
        let r = Rollout {
            n_traj: 1,
            horizon: 2,
            obs_dim: 6,
            act_dim: 6,
            obs: vec![0.0; 12],
            actions: vec![0.0; 12],
            rewards: vec![0.0; 2],
            positions: vec![[0.0; 3]; 2],
            commands: vec![[0.0, 0.0, 0.0, 0.0, 0.0, 600.0], [0.0; 6]],
            start_commands: vec![[0.0, 600.0, 300.0, 50.0, 590.0, 300.0]],
            targets: vec![[0.0; 3]],
            delta_u_max_kpa: 100.0,
            p_max_kpa: 600.0,
        };
        assert_eq!(r.command_before(0), r.start_commands[0]);
        assert_eq!(r.command_before(1), r.commands[0]);
        let mu = [
            // t = 0: below a vented muscle, above a full one, past the action clip, past
            // u = 50 kPa's floor of −0.5, inside (0.05 < 0.1 of headroom), inside.
            -0.7, 0.4, 1.5, -0.8, 0.05, -0.2, //
            // t = 1 (after the commands of step 0): inside, below vented, …, above full.
            0.3, -0.1, 0.0, 0.0, 0.0, 0.2,
        ];
        let s = r.mean_saturation(&mu);
        let want = [
            -0.7, 0.4, 0.5, -0.3, 0.0, 0.0, //
            0.0, -0.1, 0.0, 0.0, 0.0, 0.2,
        ];
        for (i, (a, b)) in s.iter().zip(&want).enumerate() {
            assert!((a - b).abs() < 1e-12, "component {i}: {a} vs {b}");
        }
        // A rollout records the reset's commands (vented) and the limits it ran under.
        let pol = tiny_policy();
        let mut env = VecEnv::new(
            ParBatch::new(Twin::default(), 3),
            pcm_env::EnvConfig::default(),
            &[pcm_env::PAPER_TASK_1; 3],
        )
        .unwrap();
        let r = rollout(&mut env, &pol, 1, ActionMode::Sample(2)).unwrap();
        assert_eq!(r.start_commands, vec![[0.0; 6]; 3]);
        assert_eq!((r.delta_u_max_kpa, r.p_max_kpa), (100.0, 600.0));
        let both = Rollout::concat(&[r.clone(), r.clone()]).unwrap();
        assert_eq!(both.start_commands.len(), 6);
        // Trajectory 3 is the second part's first: its step 2 follows that part's command 1.
        assert_eq!(both.command_before(3 * r.horizon + 2), r.commands[1]);
        assert_eq!(both.command_before(3 * r.horizon), [0.0; 6]);
    }

    #[test]
    fn concat_keeps_every_trajectory_in_order() {
        let pol = tiny_policy();
        let task = [pcm_env::PAPER_TASK_1];
        let mut env =
            VecEnv::new(ParBatch::new(Twin::default(), 1), Default::default(), &task).unwrap();
        let parts: Vec<Rollout> = (0..3)
            .map(|k| rollout(&mut env, &pol, k, ActionMode::Sample(k)).unwrap())
            .collect();
        let all = Rollout::concat(&parts).unwrap();
        assert_eq!(all.n_traj, 3);
        assert_eq!(all.rewards.len(), 3 * all.horizon);
        for (k, p) in parts.iter().enumerate() {
            let h = all.horizon;
            assert_eq!(&all.rewards[k * h..(k + 1) * h], &p.rewards[..]);
            assert_eq!(&all.obs[k * h * 6..(k + 1) * h * 6], &p.obs[..]);
            assert_eq!(all.final_error(k), p.final_error(0));
        }
        assert!(Rollout::concat(&[]).is_none());
    }

    /// A small f64 policy (6 → 8 → 6, log-std −1) for the rollout tests.
    fn test_policy(seed: u64) -> GaussianMlp<f64> {
        let arch = crate::Arch {
            obs_dim: 6,
            hidden: vec![8],
            act_dim: 6,
        };
        GaussianMlp::<f64>::init(arch, -1.0, seed).unwrap()
    }

    #[test]
    fn recomputed_rewards_match_the_environment() {
        // With the environment's own kind and scale, `with_reward` gives back its rewards
        // exactly; with the distance kind, −‖x_t − x*‖/scale of the stored positions.
        let pol = test_policy(2);
        let targets = [pcm_env::PAPER_TASK_1, pcm_env::PAPER_TASK_2];
        let mut env = VecEnv::new(
            ParBatch::new(Twin::default(), 2),
            Default::default(),
            &targets,
        )
        .unwrap();
        let r = rollout(&mut env, &pol, 1, ActionMode::Sample(2)).unwrap();
        let scale = env.config().reward_scale_mm;
        let same = r.with_reward(env.config().reward, scale);
        assert_eq!(same.rewards, r.rewards);
        let d = r.with_reward(pcm_env::RewardKind::Distance, scale);
        for (i, &rew) in d.rewards.iter().enumerate() {
            let (x, t) = (r.positions[i], r.targets[i / r.horizon]);
            let dist =
                ((x[0] - t[0]).powi(2) + (x[1] - t[1]).powi(2) + (x[2] - t[2]).powi(2)).sqrt();
            assert!((rew + dist / scale).abs() < 1e-12, "{i}: {rew} vs {dist}");
        }
        assert_ne!(d.rewards, r.rewards);
    }

    #[test]
    fn antithetic_pairs_take_opposite_noise() {
        let pol = test_policy(5);
        let n = 5;
        let mut env = VecEnv::new(
            ParBatch::new(Twin::default(), n),
            Default::default(),
            &vec![pcm_env::PAPER_TASK_1; n],
        )
        .unwrap();
        let r = rollout(&mut env, &pol, 7, ActionMode::Antithetic(9)).unwrap();
        let (h, k) = (r.horizon, r.act_dim);
        let mut differs = false;
        for t in 0..h {
            let mu = |b: usize| {
                let row = b * h + t;
                let f = pol.forward(&r.obs[row * 6..(row + 1) * 6], 1).unwrap();
                f.mu
            };
            for pair in 0..n / 2 {
                let (e, o) = (2 * pair, 2 * pair + 1);
                let (me, mo) = (mu(e), mu(o));
                for j in 0..k {
                    let ne = r.actions[(e * h + t) * k + j] - me[j];
                    let no = r.actions[(o * h + t) * k + j] - mo[j];
                    assert!(
                        (ne + no).abs() < 1e-12,
                        "t {t} pair {pair} dim {j}: {ne} {no}"
                    );
                    differs |= ne.abs() > 1e-3;
                }
            }
        }
        assert!(differs, "no exploration noise at all");
        // The odd last arm samples on its own, and plain sampling is not mirrored.
        let s = rollout(&mut env, &pol, 7, ActionMode::Sample(9)).unwrap();
        let first = |x: &Rollout, b: usize| x.actions[(b * h) * k];
        assert_eq!(
            first(&s, 0),
            first(&r, 0),
            "arm 0 draws the same noise in both modes"
        );
        assert_ne!(first(&s, 1), first(&r, 1));
    }
}
