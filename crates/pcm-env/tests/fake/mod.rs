//! A small deterministic fake backend for the environment tests: the tip follows the command
//! through a first-order lag plus seeded noise, so every effect of the environment (clipping,
//! seeding, lag between steps) is visible.

use pcm_core::{check_finite, Dynamics, DynamicsError, Position, Pressures};

/// Fake arm: state s ← s + 0.5 (u − s) per step; tip = (s11 − s12, s21 − s22, 830 − Σ s / 10) +
/// noise, noise from an LCG seeded at reset.
#[derive(Debug, Clone)]
pub struct FakeArm {
    pub state: Pressures,
    pub rng: u64,
    pub noise_mm: f64,
    pub last_command: Pressures,
}

impl FakeArm {
    pub fn new(noise_mm: f64) -> Self {
        Self {
            state: [0.0; 6],
            rng: 0,
            noise_mm,
            last_command: [0.0; 6],
        }
    }

    fn noise(&mut self) -> f64 {
        self.rng = self
            .rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * self.noise_mm
    }

    fn tip(&mut self) -> Position {
        let s = self.state;
        let n = [self.noise(), self.noise(), self.noise()];
        [
            s[0] - s[1] + n[0],
            s[3] - s[4] + n[1],
            830.0 - s.iter().sum::<f64>() / 10.0 + n[2],
        ]
    }
}

impl Dynamics for FakeArm {
    fn dt(&self) -> f64 {
        0.1
    }
    fn p_max(&self) -> f64 {
        600.0
    }
    fn reset(&mut self, pressures: &Pressures, seed: u64) -> Result<Position, DynamicsError> {
        check_finite("initial pressures", pressures)?;
        self.state = *pressures;
        self.rng = seed;
        Ok(self.tip())
    }
    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError> {
        check_finite("command", command)?;
        self.last_command = *command;
        for (s, u) in self.state.iter_mut().zip(command) {
            *s += 0.5 * (u - *s);
        }
        Ok(self.tip())
    }
}
