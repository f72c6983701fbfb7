//! Pressure supply of one muscle: transport delay, asymmetric first-order lag, clamp, and
//! rate-independent hysteresis of the effective pressure.
//!
//! ```text
//!   valve target  u(t − t_d)                                  transport delay t_d
//!   τ Ṗ = u − P,  τ = τ_fill if u > P else τ_exhaust          asymmetric lag, P ∈ [0, p_max]
//!   z ← clamp(z + 2 ΔP / w, −1, 1)                            play operator of width w
//!   P_eff = P − ΔP_h · z · P / p_max                           hysteresis
//! ```
//!
//! Each substep of length h integrates the lag exactly (P ← u + (P − u)·e^{−h/τ}), so the
//! response to a step settles with exactly the configured time constants.
//!
//! The offset is proportional to the pressure (ΔP_h is the half-height of the loop at p_max),
//! as the braid friction of a McKibben muscle grows with its pressure: an empty muscle exerts no
//! force whatever its history, so the arm at rest is where it should be, and the position loop
//! stays a few millimetres wide although the arm is most sensitive at low pressure (a constant
//! 15 kPa offset would open a ≈ 40 mm loop in z there).

use crate::lanes::Real;

/// Precomputed lag factors e^{−h/τ} for one substep length h.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LagFactors {
    /// e^{−h/τ_fill}.
    pub fill: f64,
    /// e^{−h/τ_exhaust}.
    pub exhaust: f64,
}

impl LagFactors {
    /// Factors for substep `h` (s) and time constants `tau_fill`, `tau_exhaust` (s; 0 = instant).
    pub fn new(h: f64, tau_fill: f64, tau_exhaust: f64) -> Self {
        let f = |tau: f64| if tau > 0.0 { (-h / tau).exp() } else { 0.0 };
        Self {
            fill: f(tau_fill),
            exhaust: f(tau_exhaust),
        }
    }
}

/// Hysteresis parameters: ΔP_h (kPa), transition width w (kPa) and the reference pressure.
#[derive(Debug, Clone, Copy)]
pub struct Hysteresis {
    /// Half the loop height ΔP_h at p_max (kPa).
    pub amplitude: f64,
    /// Transition width w (kPa).
    pub width: f64,
    /// p_max (kPa), where the offset reaches ΔP_h.
    pub p_max: f64,
}

impl Hysteresis {
    /// Advance the play state `z` for a pressure change `dp` (kPa).
    #[inline(always)]
    pub fn update<T: Real>(&self, z: T, dp: T) -> T {
        if self.width > 0.0 {
            (z + T::splat(2.0) * dp / T::splat(self.width)).clamp(-1.0, 1.0)
        } else {
            T::select(dp.equal(T::splat(0.0)), z, dp.signum())
        }
    }

    /// Effective pressure P_eff = P − ΔP_h · z · P/p_max (kPa).
    #[inline(always)]
    pub fn effective<T: Real>(&self, p: T, z: T) -> T {
        (p * (T::splat(1.0) - T::splat(self.amplitude) * z / T::splat(self.p_max)))
            .max(T::splat(0.0))
    }
}

/// Advance one muscle's pressure `p` (kPa) over a substep towards `target` (kPa).
#[inline(always)]
pub fn lag_step<T: Real>(p: T, target: T, lag: &LagFactors, p_max: f64) -> T {
    let factor = T::select(target.greater(p), T::splat(lag.fill), T::splat(lag.exhaust));
    (target + (p - target) * factor).clamp(0.0, p_max)
}

/// One muscle over one substep: the pressure `p` (kPa) lags towards `target`, the play state
/// `z` follows the change, and the effective pressure (in Pa, for the mechanics) comes out.
/// Returns (new pressure, new z, effective pressure in Pa).
#[inline(always)]
pub fn muscle_substep<T: Real>(
    hyst: &Hysteresis,
    p: T,
    z: T,
    target: T,
    lag: &LagFactors,
    p_max: f64,
) -> (T, T, T) {
    let new = lag_step(p, target, lag, p_max);
    let z = hyst.update(z, new - p);
    (new, z, hyst.effective(new, z) * T::splat(1e3))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lag_is_exact_exponential() {
        let lag = LagFactors::new(0.01, 0.1, 0.2);
        let mut p = 0.0;
        for _ in 0..10 {
            p = lag_step(p, 300.0, &lag, 600.0);
        }
        assert!((p - 300.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-9);
        for _ in 0..20 {
            p = lag_step(p, 0.0, &lag, 600.0);
        }
        assert!((p - 300.0 * (1.0 - (-1.0f64).exp()) * (-1.0f64).exp()).abs() < 1e-9);
    }

    #[test]
    fn play_operator_saturates_after_the_width() {
        let h = Hysteresis {
            amplitude: 15.0,
            width: 30.0,
            p_max: 600.0,
        };
        let mut z = 0.0;
        z = h.update(z, 15.0);
        assert_eq!(z, 1.0);
        z = h.update(z, -15.0);
        assert_eq!(z, 0.0);
        z = h.update(z, -100.0);
        assert_eq!(z, -1.0);
        assert_eq!(h.effective(0.0, -1.0), 0.0);
        assert_eq!(h.effective(600.0, 1.0), 585.0);
        assert_eq!(h.effective(300.0, -1.0), 307.5);
    }
}
