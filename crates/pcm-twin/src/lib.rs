//! The physics twin of the two-section pneumatic arm (SPEC §3): it generates the training data,
//! checks every policy and sits behind the emulated hardware.
//!
//! One control period of [`Twin::step`]:
//! 1. the command is checked (finite) and clamped to [0, p_max];
//! 2. for the first `delay_s` the valves still follow the previous command, then the new one
//!    ([`pneumatics`]: transport delay, asymmetric lag, clamp, hysteresis);
//! 3. in every substep the effective pressures drive the first-order mechanics of both sections
//!    ([`mechanics`]: Tondu–Lopez muscles, backbone stiffness, D q̇ = Q − ∇U, linearly implicit);
//! 4. the tip follows from the PCC kinematics ([`kinematics`]) plus seeded camera noise.
//!
//! [`Twin::shape`] and [`TwinConfig::static_shape`] give the backbone and muscle lines for
//! drawing ([`shape`]).
//!
//! Substep lengths are fixed when the twin is built: one substep covers the delay, the rest of
//! the period is split into ⌈(dt − delay)/substep_s⌉ equal substeps.

#![forbid(unsafe_code)]

pub mod babble;
mod batch;
pub mod ik;
pub mod kinematics;
pub mod lanes;
pub mod mechanics;
pub mod pneumatics;
pub mod shape;

pub use batch::TwinBatch;
use lanes::Real;
use mechanics::{SectionMechanics, Q3};
use nalgebra::Vector3;
use pcm_core::{
    check_finite, Dynamics, DynamicsError, Position, Pressures, MUSCLE_ANGLES_DEG, N_MUSCLES,
};
use pneumatics::{Hysteresis, LagFactors};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
pub use shape::{arm_shape, ArmShape, DEFAULT_SHAPE_POINTS};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Every parameter of the twin, with the defaults of SPEC §3. Units are in the field names.
///
/// A plant (a lab arm that is not the default twin, SPEC §13) is a TOML file of these fields:
/// any subset, the rest default; unknown keys and out-of-range values are errors
/// ([`TwinConfig::load`], [`TwinFileError`]). [`TwinConfig::validate`] enforces these ranges:
///
/// | field | default | valid range |
/// |---|---|---|
/// | `dt_s` | 0.1 | 0.0001 < dt_s ≤ 10 |
/// | `substep_s` | 0.02 | 0.00001 < substep_s ≤ dt_s |
/// | `p_max_kpa` | 600 | 0 < p_max_kpa ≤ 1000 |
/// | `section_length_mm` | 415 | 10 < section_length_mm < 5000 |
/// | `radius_mm` | 37.5 | 1 < radius_mm < 500 |
/// | `muscle_radius_mm` | 8 | 0.1 < muscle_radius_mm < 100 |
/// | `braid_angle_deg` | 25 | 5 < braid_angle_deg < 54 |
/// | `contraction_k` | 1.45 | 1 ≤ contraction_k < 3 |
/// | `muscle_gain` | 1 | 0 < muscle_gain < 10 |
/// | `axial_stiffness_n_per_m` | 4000 | 0 < axial_stiffness_n_per_m ≤ 1e6 |
/// | `bending_stiffness_nm2` | 5 | 0 < bending_stiffness_nm2 ≤ 1000 |
/// | `bending_damping_ns_per_m` | 100 | 0 < bending_damping_ns_per_m ≤ 1e6 |
/// | `axial_damping_ns_per_m` | 100 | 0 < axial_damping_ns_per_m ≤ 1e6 |
/// | `delay_s` | 0.01 | 0 ≤ delay_s < dt_s |
/// | `tau_fill_s` | 0.1 | 0 ≤ tau_fill_s ≤ 100 |
/// | `tau_exhaust_s` | 0.2 | 0 ≤ tau_exhaust_s ≤ 100 |
/// | `hysteresis_kpa` | 15 | 0 ≤ hysteresis_kpa ≤ p_max_kpa/4 |
/// | `hysteresis_width_kpa` | 30 | 2·hysteresis_kpa ≤ hysteresis_width_kpa ≤ p_max_kpa |
/// | `noise_mm` | 0.5 | 0 ≤ noise_mm ≤ 100 |
///
/// Every value must also be finite. SPEC §3's task-to-task variation knobs map onto fields:
/// stiffness → `bending_stiffness_nm2` (and `axial_stiffness_n_per_m`), lags → `delay_s`,
/// `tau_fill_s`, `tau_exhaust_s`, hysteresis → `hysteresis_kpa`, `hysteresis_width_kpa`, muscle
/// gain → `muscle_gain`. A payload has no field: the twin's mechanics have no gravity term.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TwinConfig {
    /// Control period dt (s).
    pub dt_s: f64,
    /// Longest mechanics/pneumatics substep inside a control period (s).
    pub substep_s: f64,
    /// Upper pressure limit p_max (kPa).
    pub p_max_kpa: f64,
    /// Rest length L₀ of each section and its muscles (mm).
    pub section_length_mm: f64,
    /// Pitch radius d of the muscles about the backbone (mm).
    pub radius_mm: f64,
    /// Muscle radius r₀ (mm).
    pub muscle_radius_mm: f64,
    /// Braid angle α₀ of the McKibben muscles (degrees).
    pub braid_angle_deg: f64,
    /// Tondu–Lopez correction factor k.
    pub contraction_k: f64,
    /// Muscle force gain (1 = nominal; for task-to-task variation studies).
    pub muscle_gain: f64,
    /// Axial backbone stiffness k_ax (N/m).
    pub axial_stiffness_n_per_m: f64,
    /// Bending stiffness EI (N·m²).
    pub bending_stiffness_nm2: f64,
    /// Damping of the bending coordinates Δx, Δy (N·s/m).
    pub bending_damping_ns_per_m: f64,
    /// Damping of the length coordinate s (N·s/m).
    pub axial_damping_ns_per_m: f64,
    /// Transport delay of the pressure supply (s), less than dt.
    pub delay_s: f64,
    /// Fill (pressurising) time constant (s).
    pub tau_fill_s: f64,
    /// Exhaust (venting) time constant (s).
    pub tau_exhaust_s: f64,
    /// Hysteresis half-height ΔP_h at p_max (kPa); the offset scales with pressure.
    pub hysteresis_kpa: f64,
    /// Hysteresis transition width (kPa).
    pub hysteresis_width_kpa: f64,
    /// Camera noise σ per axis (mm); 0 switches it off.
    pub noise_mm: f64,
}

impl Default for TwinConfig {
    fn default() -> Self {
        Self {
            dt_s: 0.1,
            substep_s: 0.02,
            p_max_kpa: 600.0,
            section_length_mm: 415.0,
            radius_mm: 37.5,
            muscle_radius_mm: 8.0,
            braid_angle_deg: 25.0,
            contraction_k: 1.45,
            muscle_gain: 1.0,
            axial_stiffness_n_per_m: 4000.0,
            bending_stiffness_nm2: 5.0,
            bending_damping_ns_per_m: 100.0,
            axial_damping_ns_per_m: 100.0,
            delay_s: 0.01,
            tau_fill_s: 0.1,
            tau_exhaust_s: 0.2,
            hysteresis_kpa: 15.0,
            hysteresis_width_kpa: 30.0,
            noise_mm: 0.5,
        }
    }
}

/// A twin parameter outside its valid range.
#[derive(Debug, Error, PartialEq)]
#[error("twin config: {field} = {value} is out of range: expected {expected}")]
pub struct TwinConfigError {
    /// The field name as in the TOML file.
    pub field: &'static str,
    /// The value given.
    pub value: f64,
    /// What was expected.
    pub expected: &'static str,
}

/// A plant file (a TOML file of [`TwinConfig`]'s fields) that cannot be used; every variant
/// names the file.
#[derive(Debug, Error)]
pub enum TwinFileError {
    /// The file cannot be read (missing, unreadable).
    #[error("plant file {}: cannot read it: {error}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
    /// The file is not TOML of `TwinConfig`'s fields: bad syntax, an unknown key (the message
    /// names it and lists the valid ones) or a value of the wrong type.
    #[error("plant file {}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (with the line and the key).
        message: String,
    },
    /// A value is out of its range (see [`TwinConfig`]).
    #[error("plant file {}: {error}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field, its value and its range.
        error: TwinConfigError,
    },
}

impl TwinFileError {
    /// The plant file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Self::Read { path, .. } | Self::Parse { path, .. } | Self::Invalid { path, .. } => path,
        }
    }
}

impl TwinConfig {
    /// Load a plant file: TOML of any subset of the fields (the rest default), validated.
    /// Errors name the file, and the key or field (see [`TwinFileError`]).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, TwinFileError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|error| TwinFileError::Read {
            path: path.to_path_buf(),
            error,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parse and validate the text of a plant file; `path` is only used in the errors.
    pub fn from_toml_str(text: &str, path: impl AsRef<Path>) -> Result<Self, TwinFileError> {
        let path = path.as_ref();
        let cfg: Self = toml::from_str(text).map_err(|e| TwinFileError::Parse {
            path: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        cfg.validate().map_err(|error| TwinFileError::Invalid {
            path: path.to_path_buf(),
            error,
        })?;
        Ok(cfg)
    }

    /// Check every field; the error names the field, its value and the valid range.
    pub fn validate(&self) -> Result<(), TwinConfigError> {
        let check = |field: &'static str, value: f64, ok: bool, expected: &'static str| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(TwinConfigError {
                    field,
                    value,
                    expected,
                })
            }
        };
        check(
            "dt_s",
            self.dt_s,
            self.dt_s > 1e-4 && self.dt_s <= 10.0,
            "0.0001 < dt_s <= 10",
        )?;
        check(
            "substep_s",
            self.substep_s,
            self.substep_s > 1e-5 && self.substep_s <= self.dt_s,
            "0.00001 < substep_s <= dt_s",
        )?;
        check(
            "p_max_kpa",
            self.p_max_kpa,
            self.p_max_kpa > 0.0 && self.p_max_kpa <= 1000.0,
            "0 < p_max_kpa <= 1000",
        )?;
        check(
            "section_length_mm",
            self.section_length_mm,
            self.section_length_mm > 10.0 && self.section_length_mm < 5000.0,
            "10 < section_length_mm < 5000",
        )?;
        check(
            "radius_mm",
            self.radius_mm,
            self.radius_mm > 1.0 && self.radius_mm < 500.0,
            "1 < radius_mm < 500",
        )?;
        check(
            "muscle_radius_mm",
            self.muscle_radius_mm,
            self.muscle_radius_mm > 0.1 && self.muscle_radius_mm < 100.0,
            "0.1 < muscle_radius_mm < 100",
        )?;
        check(
            "braid_angle_deg",
            self.braid_angle_deg,
            self.braid_angle_deg > 5.0 && self.braid_angle_deg < 54.0,
            "5 < braid_angle_deg < 54 (below the neutral angle 54.7°)",
        )?;
        check(
            "contraction_k",
            self.contraction_k,
            self.contraction_k >= 1.0 && self.contraction_k < 3.0,
            "1 <= contraction_k < 3",
        )?;
        check(
            "muscle_gain",
            self.muscle_gain,
            self.muscle_gain > 0.0 && self.muscle_gain < 10.0,
            "0 < muscle_gain < 10",
        )?;
        check(
            "axial_stiffness_n_per_m",
            self.axial_stiffness_n_per_m,
            self.axial_stiffness_n_per_m > 0.0 && self.axial_stiffness_n_per_m <= 1e6,
            "0 < axial_stiffness_n_per_m <= 1e6",
        )?;
        check(
            "bending_stiffness_nm2",
            self.bending_stiffness_nm2,
            self.bending_stiffness_nm2 > 0.0 && self.bending_stiffness_nm2 <= 1000.0,
            "0 < bending_stiffness_nm2 <= 1000",
        )?;
        check(
            "bending_damping_ns_per_m",
            self.bending_damping_ns_per_m,
            self.bending_damping_ns_per_m > 0.0 && self.bending_damping_ns_per_m <= 1e6,
            "0 < bending_damping_ns_per_m <= 1e6",
        )?;
        check(
            "axial_damping_ns_per_m",
            self.axial_damping_ns_per_m,
            self.axial_damping_ns_per_m > 0.0 && self.axial_damping_ns_per_m <= 1e6,
            "0 < axial_damping_ns_per_m <= 1e6",
        )?;
        check(
            "delay_s",
            self.delay_s,
            self.delay_s >= 0.0 && self.delay_s < self.dt_s,
            "0 <= delay_s < dt_s",
        )?;
        check(
            "tau_fill_s",
            self.tau_fill_s,
            self.tau_fill_s >= 0.0 && self.tau_fill_s <= 100.0,
            "0 <= tau_fill_s <= 100",
        )?;
        check(
            "tau_exhaust_s",
            self.tau_exhaust_s,
            self.tau_exhaust_s >= 0.0 && self.tau_exhaust_s <= 100.0,
            "0 <= tau_exhaust_s <= 100",
        )?;
        check(
            "hysteresis_kpa",
            self.hysteresis_kpa,
            self.hysteresis_kpa >= 0.0 && self.hysteresis_kpa <= 0.25 * self.p_max_kpa,
            "0 <= hysteresis_kpa <= p_max_kpa/4",
        )?;
        check(
            "hysteresis_width_kpa",
            self.hysteresis_width_kpa,
            self.hysteresis_width_kpa >= 2.0 * self.hysteresis_kpa
                && self.hysteresis_width_kpa <= self.p_max_kpa,
            "2·hysteresis_kpa <= hysteresis_width_kpa <= p_max_kpa",
        )?;
        check(
            "noise_mm",
            self.noise_mm,
            self.noise_mm >= 0.0 && self.noise_mm <= 100.0,
            "0 <= noise_mm <= 100",
        )?;
        Ok(())
    }

    /// The SI-unit mechanics of one section (both sections are identical).
    pub fn section_mechanics(&self) -> SectionMechanics {
        let alpha = self.braid_angle_deg.to_radians();
        let r0 = self.muscle_radius_mm * 1e-3;
        SectionMechanics {
            dirs: MUSCLE_ANGLES_DEG.map(|a| {
                let psi = a.to_radians();
                (psi.cos(), psi.sin())
            }),
            d: self.radius_mm * 1e-3,
            l0: self.section_length_mm * 1e-3,
            area: std::f64::consts::PI * r0 * r0,
            a: 3.0 / alpha.tan().powi(2),
            b: 1.0 / alpha.sin().powi(2),
            k: self.contraction_k,
            gain: self.muscle_gain,
            k_ax: self.axial_stiffness_n_per_m,
            ei: self.bending_stiffness_nm2,
            c_bend: self.bending_damping_ns_per_m,
            c_axial: self.axial_damping_ns_per_m,
        }
    }

    /// Quasi-static tip (mm) at pressures `p` (kPa): both sections at equilibrium, hysteresis at
    /// the centre of its loop, no lag and no noise.
    pub fn static_tip(&self, p: &Pressures) -> Position {
        let m = self.section_mechanics();
        let rest = Vector3::new(0.0, 0.0, m.l0);
        let q1 = m.equilibrium(rest, &[p[0] * 1e3, p[1] * 1e3, p[2] * 1e3]).0;
        let q2 = m.equilibrium(rest, &[p[3] * 1e3, p[4] * 1e3, p[5] * 1e3]).0;
        to_mm(kinematics::tip(&q1, &q2, m.d))
    }

    /// Quasi-static tip (mm) and its Jacobian with respect to the pressures (mm/kPa, 3 × 6),
    /// from the implicit function theorem at equilibrium: ∂q/∂P = K⁻¹ ∂f/∂P,
    /// ∂f/∂Pᵢ = vᵢ ∂Fᵢ/∂Pᵢ, then ∂tip/∂P = ∂tip/∂q · ∂q/∂P.
    pub fn static_tip_jacobian(&self, p: &Pressures) -> (Position, [[f64; N_MUSCLES]; 3]) {
        let m = self.section_mechanics();
        let rest = Vector3::new(0.0, 0.0, m.l0);
        let mut qs = [rest; 2];
        let mut dq_dp = [[Vector3::zeros(); 3]; 2];
        for sec in 0..2 {
            let ps = [p[3 * sec] * 1e3, p[3 * sec + 1] * 1e3, p[3 * sec + 2] * 1e3];
            let (q, k) = m.equilibrium(rest, &ps);
            qs[sec] = q;
            let l = m.lengths(&q);
            for i in 0..3 {
                let (c, s) = m.dirs[i];
                // ∂f/∂Pᵢ per kPa.
                let df = Vector3::new(c, s, -1.0) * (m.force_per_pressure(l[i]) * 1e3);
                dq_dp[sec][i] = mechanics::solve3(&k, &df).unwrap_or_else(Vector3::zeros);
            }
        }
        let (tip, jq) = kinematics::tip_jacobian(&qs[0], &qs[1], m.d);
        let mut j = [[0.0; N_MUSCLES]; 3];
        for (row, jrow) in j.iter_mut().enumerate() {
            for (col, out) in jrow.iter_mut().enumerate() {
                let (sec, i) = (col / 3, col % 3);
                let dq = dq_dp[sec][i];
                *out = 1e3 * (0..3).map(|k| jq[row][3 * sec + k] * dq[k]).sum::<f64>();
            }
        }
        (to_mm(tip), j)
    }
}

fn to_mm(v: Vector3<f64>) -> Position {
    [v.x * 1e3, v.y * 1e3, v.z * 1e3]
}

/// The constants of one control period: mechanics, hysteresis, substep lengths and lag
/// factors. [`Period::advance`] is the one implementation of a control period's physics, for
/// one arm ([`Twin`], `T = f64`) and for lanes of arms ([`TwinBatch`], `T = F64x8`).
#[derive(Debug, Clone)]
pub(crate) struct Period {
    pub(crate) mech: SectionMechanics,
    pub(crate) hyst: Hysteresis,
    pub(crate) p_max: f64,
    /// Substep lengths: (delay phase, rest of the period) and the count of the latter.
    pub(crate) h_delay: f64,
    pub(crate) h_main: f64,
    pub(crate) n_main: usize,
    pub(crate) lag_delay: LagFactors,
    pub(crate) lag_main: LagFactors,
}

/// The physical state of one arm (`T = f64`) or of lanes of arms (`T = F64x8`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct ArmState<T> {
    /// Actual muscle pressures (kPa).
    pub(crate) pressure: [T; N_MUSCLES],
    /// The command in force before the current one (the valves follow it during the delay).
    pub(crate) prev_command: [T; N_MUSCLES],
    /// Hysteresis play states z ∈ [−1, 1].
    pub(crate) z: [T; N_MUSCLES],
    /// Section configurations (Δx, Δy, s) in m.
    pub(crate) q: [Q3<T>; 2],
}

impl<T: Real> ArmState<T> {
    /// Zero pressures, straight sections of length `l0` (m).
    pub(crate) fn rest(l0: f64) -> Self {
        let zero = T::splat(0.0);
        Self {
            pressure: [zero; N_MUSCLES],
            prev_command: [zero; N_MUSCLES],
            z: [zero; N_MUSCLES],
            q: [[zero, zero, T::splat(l0)]; 2],
        }
    }
}

impl Period {
    /// One substep of length `h` towards `target` with lag factors `lag`.
    #[inline(always)]
    fn substep<T: Real>(
        &self,
        st: &mut ArmState<T>,
        target: &[T; N_MUSCLES],
        lag: LagFactors,
        h: f64,
    ) {
        let mut p_eff = [T::splat(0.0); N_MUSCLES];
        for i in 0..N_MUSCLES {
            (st.pressure[i], st.z[i], p_eff[i]) = pneumatics::muscle_substep(
                &self.hyst,
                st.pressure[i],
                st.z[i],
                target[i],
                &lag,
                self.p_max,
            );
        }
        st.q[0] = self
            .mech
            .step_of(st.q[0], [p_eff[0], p_eff[1], p_eff[2]], h);
        st.q[1] = self
            .mech
            .step_of(st.q[1], [p_eff[3], p_eff[4], p_eff[5]], h);
    }

    /// One control period under the (finite, clamped) command `cmd`: the delay substep
    /// towards the previous command, then the main substeps towards `cmd`.
    #[inline(always)]
    pub(crate) fn advance<T: Real>(&self, st: &mut ArmState<T>, cmd: &[T; N_MUSCLES]) {
        if self.h_delay > 0.0 {
            let prev = st.prev_command;
            self.substep(st, &prev, self.lag_delay, self.h_delay);
        }
        for _ in 0..self.n_main {
            self.substep(st, cmd, self.lag_main, self.h_main);
        }
        st.prev_command = *cmd;
    }
}

/// The physics twin: a [`Dynamics`] backend with the full state (pressures, lag, hysteresis,
/// section configurations, noise generator). [`Clone`] copies all of it.
#[derive(Debug, Clone)]
pub struct Twin {
    cfg: TwinConfig,
    period: Period,
    st: ArmState<f64>,
    rng: ChaCha8Rng,
}

impl Default for Twin {
    fn default() -> Self {
        Self::new(TwinConfig::default()).expect("the default twin config is valid")
    }
}

impl Twin {
    /// Build a twin at rest (zero pressures, settled) from a validated config.
    pub fn new(cfg: TwinConfig) -> Result<Self, TwinConfigError> {
        cfg.validate()?;
        let mech = cfg.section_mechanics();
        let h_delay = cfg.delay_s;
        let rest_of_period = cfg.dt_s - cfg.delay_s;
        let n_main = (rest_of_period / cfg.substep_s - 1e-9).ceil().max(1.0) as usize;
        let h_main = rest_of_period / n_main as f64;
        Ok(Self {
            st: ArmState::rest(mech.l0),
            period: Period {
                hyst: Hysteresis {
                    amplitude: cfg.hysteresis_kpa,
                    width: cfg.hysteresis_width_kpa,
                    p_max: cfg.p_max_kpa,
                },
                p_max: cfg.p_max_kpa,
                h_delay,
                h_main,
                n_main,
                lag_delay: LagFactors::new(h_delay, cfg.tau_fill_s, cfg.tau_exhaust_s),
                lag_main: LagFactors::new(h_main, cfg.tau_fill_s, cfg.tau_exhaust_s),
                mech,
            },
            rng: ChaCha8Rng::seed_from_u64(0),
            cfg,
        })
    }

    /// The configuration this twin was built from.
    pub fn config(&self) -> &TwinConfig {
        &self.cfg
    }

    /// Quasi-static tip at `p` (see [`TwinConfig::static_tip`]).
    pub fn static_tip(&self, p: &Pressures) -> Position {
        self.cfg.static_tip(p)
    }

    /// Current noise-free tip (mm).
    pub fn true_tip(&self) -> Position {
        tip_of(&self.st.q, self.period.mech.d)
    }

    /// Actual muscle pressures after delay and lag (kPa).
    pub fn pressures(&self) -> Pressures {
        self.st.pressure
    }

    /// Section configurations q = (Δx, Δy, s) in mm.
    pub fn sections(&self) -> [[f64; 3]; 2] {
        self.st.q.map(|q| q.map(|v| v * 1e3))
    }

    /// Section configurations as vectors (m).
    pub(crate) fn section_vectors(&self) -> [Vector3<f64>; 2] {
        self.st.q.map(Vector3::from)
    }

    fn measure(&mut self) -> Position {
        measure(self.true_tip(), self.cfg.noise_mm, &mut self.rng)
    }

    fn clamp(&self, p: &Pressures) -> Pressures {
        p.map(|v| v.clamp(0.0, self.cfg.p_max_kpa))
    }

    /// What [`Dynamics::reset`] to `pressures` with `seed` sets — the state, the noise
    /// generator after the first measurement, and that measurement — without touching `self`
    /// (the result depends on the configuration alone), so [`TwinBatch`] can reset arms on
    /// several threads from one template.
    pub(crate) fn settled(
        &self,
        pressures: &Pressures,
        seed: u64,
    ) -> Result<(ArmState<f64>, ChaCha8Rng, Position), DynamicsError> {
        check_finite("initial pressures", pressures)?;
        let p = self.clamp(pressures);
        let mech = &self.period.mech;
        let rest = Vector3::new(0.0, 0.0, mech.l0);
        let q = [0, 1].map(|sec| {
            let ps = [p[3 * sec] * 1e3, p[3 * sec + 1] * 1e3, p[3 * sec + 2] * 1e3];
            let q = mech.equilibrium(rest, &ps).0;
            [q.x, q.y, q.z]
        });
        let st = ArmState {
            pressure: p,
            prev_command: p,
            z: [0.0; N_MUSCLES],
            q,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let pos = measure(
            tip_of(&st.q, self.period.mech.d),
            self.cfg.noise_mm,
            &mut rng,
        );
        Ok((st, rng, pos))
    }

    /// The state after a reset, for [`TwinBatch`] to copy into a lane.
    pub(crate) fn state(&self) -> (&ArmState<f64>, &ChaCha8Rng) {
        (&self.st, &self.rng)
    }

    /// The constants of a control period.
    pub(crate) fn period(&self) -> &Period {
        &self.period
    }
}

/// Noise-free tip (mm) of section configurations `q` (m).
#[inline]
pub(crate) fn tip_of(q: &[Q3<f64>; 2], d: f64) -> Position {
    to_mm(kinematics::tip(
        &Vector3::from(q[0]),
        &Vector3::from(q[1]),
        d,
    ))
}

/// The camera: `tip` (mm) plus seeded noise of σ = `noise_mm` per axis, x, y, z in turn.
#[inline]
pub(crate) fn measure(mut tip: Position, noise_mm: f64, rng: &mut ChaCha8Rng) -> Position {
    if noise_mm > 0.0 {
        for v in &mut tip {
            let n: f64 = StandardNormal.sample(rng);
            *v += noise_mm * n;
        }
    }
    tip
}

impl Dynamics for Twin {
    fn dt(&self) -> f64 {
        self.cfg.dt_s
    }

    fn p_max(&self) -> f64 {
        self.cfg.p_max_kpa
    }

    fn reset(&mut self, pressures: &Pressures, seed: u64) -> Result<Position, DynamicsError> {
        let (st, rng, pos) = self.settled(pressures, seed)?;
        self.st = st;
        self.rng = rng;
        Ok(pos)
    }

    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError> {
        check_finite("command", command)?;
        let cmd = self.clamp(command);
        self.period.advance(&mut self.st, &cmd);
        Ok(self.measure())
    }
}

#[cfg(test)]
mod tests;
