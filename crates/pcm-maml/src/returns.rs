//! Discounted returns, generalised advantage estimation and per-task normalisation (SPEC §7).
//!
//! Trajectories have a fixed horizon H (the reaching environment never terminates early) and are
//! stored row-major, trajectory by trajectory: index `i·H + t`. The reward r_t is the one received
//! after action a_t; the episode ends after step H − 1 (V_H = 0).

/// Discounted reward-to-go G_t = Σ_{k=t}^{H−1} γ^{k−t} r_k for every step of every trajectory.
pub fn discounted_returns(rewards: &[f64], horizon: usize, gamma: f64) -> Vec<f64> {
    let mut out = vec![0.0; rewards.len()];
    if horizon == 0 {
        return out;
    }
    for (r, g) in rewards.chunks(horizon).zip(out.chunks_mut(horizon)) {
        let mut acc = 0.0;
        for t in (0..r.len()).rev() {
            acc = r[t] + gamma * acc;
            g[t] = acc;
        }
    }
    out
}

/// GAE(λ): δ_t = r_t + γ V_{t+1} − V_t (V_H = 0), Â_t = Σ_{l≥0} (γλ)^l δ_{t+l}.
/// With λ = 1 this is G_t − V_t.
pub fn gae(rewards: &[f64], values: &[f64], horizon: usize, gamma: f64, lambda: f64) -> Vec<f64> {
    let mut out = vec![0.0; rewards.len()];
    if horizon == 0 {
        return out;
    }
    for ((r, v), a) in rewards
        .chunks(horizon)
        .zip(values.chunks(horizon))
        .zip(out.chunks_mut(horizon))
    {
        let mut acc = 0.0;
        for t in (0..r.len()).rev() {
            let next = if t + 1 < r.len() { v[t + 1] } else { 0.0 };
            let delta = r[t] + gamma * next - v[t];
            acc = delta + gamma * lambda * acc;
            a[t] = acc;
        }
    }
    out
}

/// Check the discount γ and the GAE λ, both in [0, 1]; the error names the field and the value.
pub(crate) fn check_discount(gamma: f64, lambda: f64) -> Result<(), crate::MamlError> {
    for (f, v) in [("gamma", gamma), ("gae_lambda", lambda)] {
        if !(0.0..=1.0).contains(&v) {
            return Err(crate::MamlError::Config(format!(
                "{f} = {v}: expected a value in [0, 1]"
            )));
        }
    }
    Ok(())
}

/// How advantages are normalised before the policy gradient (SPEC §7: per task).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AdvantageNorm {
    /// One mean and standard deviation over all N·H samples of the task (SPEC §7).
    #[default]
    Task,
    /// One mean and standard deviation per time step t over the task's N trajectories (not the
    /// paper's): Â_{n,t} ← (Â_{n,t} − mean_n Â_{·,t}) / std_n Â_{·,t}. Every step of the episode
    /// then weighs the same in the gradient, instead of the transient's large errors drowning
    /// the final steps' small ones.
    PerStep,
}

impl AdvantageNorm {
    /// Normalise trajectory-major advantages (`adv[n·H + t]`) in place.
    pub fn apply(self, adv: &mut [f64], horizon: usize) {
        match self {
            AdvantageNorm::Task => normalize(adv),
            AdvantageNorm::PerStep => {
                if horizon == 0 {
                    return;
                }
                let n = adv.len() / horizon;
                let mut col = vec![0.0; n];
                for t in 0..horizon {
                    for (c, row) in col.iter_mut().zip(adv.chunks(horizon)) {
                        *c = row[t];
                    }
                    normalize(&mut col);
                    for (c, row) in col.iter().zip(adv.chunks_mut(horizon)) {
                        row[t] = *c;
                    }
                }
            }
        }
    }
}

/// Normalise in place to zero mean and unit standard deviation: (Â − mean)/(std + 10⁻⁸).
pub fn normalize(adv: &mut [f64]) {
    if adv.is_empty() {
        return;
    }
    let n = adv.len() as f64;
    let mean = adv.iter().sum::<f64>() / n;
    let var = adv.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / n;
    let sd = var.sqrt() + 1e-8;
    for a in adv {
        *a = (*a - mean) / sd;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn returns_by_hand() {
        let r = [1.0, 2.0, 3.0, 10.0, 0.0, 0.0];
        let g = discounted_returns(&r, 3, 0.5);
        assert_eq!(
            g,
            vec![1.0 + 0.5 * 2.0 + 0.25 * 3.0, 2.0 + 1.5, 3.0, 10.0, 0.0, 0.0]
        );
    }

    #[test]
    fn gae_with_lambda_one_is_return_minus_value() {
        let r = [1.0, -2.0, 0.5, 0.3, 0.1, -1.0];
        let v = [0.2, 0.1, -0.3, 1.0, 0.0, 0.4];
        let g = discounted_returns(&r, 3, 0.9);
        let a = gae(&r, &v, 3, 0.9, 1.0);
        for i in 0..6 {
            assert!((a[i] - (g[i] - v[i])).abs() < 1e-12);
        }
        // λ = 0: one-step TD errors.
        let a0 = gae(&r, &v, 3, 0.9, 0.0);
        assert!((a0[0] - (1.0 + 0.9 * 0.1 - 0.2)).abs() < 1e-12);
        assert!((a0[2] - (0.5 - (-0.3))).abs() < 1e-12);
    }

    #[test]
    fn normalised_advantages_have_zero_mean_unit_std() {
        let mut a = vec![1.0, 2.0, 3.0, 4.0, 10.0];
        normalize(&mut a);
        let m: f64 = a.iter().sum::<f64>() / 5.0;
        let v: f64 = a.iter().map(|x| x * x).sum::<f64>() / 5.0;
        assert!(m.abs() < 1e-12 && (v - 1.0).abs() < 1e-6);
        let mut c = vec![2.0; 4];
        normalize(&mut c);
        assert!(c.iter().all(|x| x.abs() < 1e-6 && x.is_finite()));
    }

    #[test]
    fn per_step_normalisation_standardises_every_time_step() {
        // 4 trajectories of H = 3: step 0 has large spread, step 2 a tiny one.
        let h = 3;
        let mut a = vec![
            100.0, 1.0, 0.01, -50.0, 2.0, 0.03, 20.0, -1.0, -0.02, 0.0, 0.5, 0.0,
        ];
        let mut whole = a.clone();
        AdvantageNorm::PerStep.apply(&mut a, h);
        for t in 0..h {
            let col: Vec<f64> = (0..4).map(|n| a[n * h + t]).collect();
            let m = col.iter().sum::<f64>() / 4.0;
            let v = col.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / 4.0;
            assert!(
                m.abs() < 1e-12 && (v - 1.0).abs() < 1e-5,
                "step {t}: {m} {v}"
            );
        }
        // Per task, the last step's spread stays tiny next to the first's.
        AdvantageNorm::Task.apply(&mut whole, h);
        let spread = |t: usize| {
            let c: Vec<f64> = (0..4).map(|n| whole[n * h + t]).collect();
            c.iter().copied().fold(f64::MIN, f64::max) - c.iter().copied().fold(f64::MAX, f64::min)
        };
        assert!(spread(2) < 0.01 * spread(0), "{} {}", spread(0), spread(2));
        // The order of advantages within a step is kept.
        assert!(a[0] > a[6] && a[6] > a[9] && a[9] > a[3]);
    }
}
