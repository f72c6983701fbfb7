//! The safety supervisor: the only path from a policy's or user's command to the wire.
//!
//! Per command (SPEC §10), while armed:
//! 1. a non-finite value (NaN, ±∞) is a latching fault — a clamp of NaN is still NaN;
//! 2. each channel is clamped to its [min_i, max_i] (≤ p_max): p = min(max(u, min_i), max_i);
//! 3. the value is encoded, c_i = round(c₀ + p_i (c_full − c₀)/p_full), kept inside the counts
//!    that decode into the range, c_min,i = ⌈enc(min_i)⌉ ≤ c_i ≤ c_max,i = ⌊enc(max_i)⌋, and its
//!    change from the register value last sent is limited to S = ⌊s (c_full − c₀)/p_full⌋ counts
//!    (s: the slew limit in kPa per cycle): c_i = min(max(c_i, c_prev,i − S), c_prev,i + S).
//!    The last value sent lies in [c_min,i, c_max,i], so the result still does, and on the wire
//!    the decoded pressure is within [min_i, max_i] and within s of the previous one, exactly;
//! 4. the frame is checked again by [`CountLimits::check`] with integer comparisons only,
//!    independently of the float path. A failure there is a latching fault too.
//!
//! The safe frame (every channel at its configured safe value, 0 = vent) is the one exception to
//! the slew limit: on a fault the valves go to it at once. Faults latch; leaving the faulted
//! state takes an explicit [`Supervisor::clear_fault`] and then [`Supervisor::arm`] — nothing
//! re-arms by itself.

use crate::config::{HwConfig, Scaling};
use pcm_core::{Pressures, N_MUSCLES};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// What went wrong, by category.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// A command contained NaN or ±∞.
    NonFiniteCommand,
    /// The encoded register values failed the independent integer check.
    EncodedCheck,
    /// No new command within the configured number of control periods.
    CommandDeadline,
    /// No new tracker frame within the staleness limit.
    TrackerStale,
    /// Invalid tracker frames (valid flag false, non-finite, unparsable).
    TrackerInvalid,
    /// The measured position left the workspace box.
    Workspace,
    /// Measured pressures disagree with the set-points for too long.
    PressureMismatch,
    /// The serial link failed (timeouts after retries, CRC errors, port gone).
    Link,
    /// The module answered with a Modbus exception.
    Exception,
    /// The set-point registers read back differ from what was written.
    Readback,
    /// Ctrl-C, SIGTERM, SIGHUP or an explicit stop.
    Interrupted,
    /// A panic somewhere in the process.
    Panic,
    /// The device handle was dropped while armed.
    Dropped,
    /// The MCAP log could not be written.
    Log,
}

impl FaultKind {
    /// Short snake_case name (as in the MCAP log).
    pub fn name(self) -> &'static str {
        match self {
            Self::NonFiniteCommand => "non_finite_command",
            Self::EncodedCheck => "encoded_check",
            Self::CommandDeadline => "command_deadline",
            Self::TrackerStale => "tracker_stale",
            Self::TrackerInvalid => "tracker_invalid",
            Self::Workspace => "workspace",
            Self::PressureMismatch => "pressure_mismatch",
            Self::Link => "link",
            Self::Exception => "exception",
            Self::Readback => "readback",
            Self::Interrupted => "interrupted",
            Self::Panic => "panic",
            Self::Dropped => "dropped",
            Self::Log => "log",
        }
    }
}

/// A latched fault with its reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fault {
    /// Category.
    pub kind: FaultKind,
    /// Human-readable reason, naming the values involved.
    pub reason: String,
}

impl Fault {
    /// A fault of `kind` for `reason`.
    pub fn new(kind: FaultKind, reason: impl Into<String>) -> Self {
        Self {
            kind,
            reason: reason.into(),
        }
    }
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.kind.name(), self.reason)
    }
}

/// The supervisor's state.
#[derive(Debug, Clone, PartialEq)]
pub enum SafetyState {
    /// Not armed: the safe values are sent (the state at start and after a disarm).
    Vented,
    /// Armed: filtered commands are sent.
    Armed,
    /// A fault latched: the safe values are sent until the fault is cleared explicitly.
    Faulted(Fault),
}

impl SafetyState {
    /// Short name: `vented`, `armed`, `faulted`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Vented => "vented",
            Self::Armed => "armed",
            Self::Faulted(_) => "faulted",
        }
    }
}

/// Why a command was not passed on.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SafetyError {
    /// The supervisor is not armed.
    #[error("not armed (arm the device explicitly first)")]
    NotArmed,
    /// A fault is latched (possibly by this very command).
    #[error("safety fault {0}")]
    Fault(Fault),
}

/// A command that passed the filter.
#[derive(Debug, Clone, PartialEq)]
pub struct Filtered {
    /// The command as requested (kPa).
    pub requested: Pressures,
    /// What goes on the wire, decoded back to kPa from `registers`.
    pub applied: Pressures,
    /// The register values to write, in muscle order.
    pub registers: [u16; N_MUSCLES],
}

/// Register-level limits, precomputed from the config once (the independent check).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CountLimits {
    /// Lowest allowed count per channel.
    pub min: [u16; N_MUSCLES],
    /// Highest allowed count per channel.
    pub max: [u16; N_MUSCLES],
    /// Counts of the safe state.
    pub safe: [u16; N_MUSCLES],
    /// Largest allowed change per cycle, in counts.
    pub slew: u32,
}

impl CountLimits {
    /// The count limits of `cfg`: c_min = ⌈enc(min)⌉, c_max = ⌊enc(max)⌋ (the counts whose
    /// pressures lie in [min, max]), c_safe = round(enc(safe)) kept in [c_min, c_max],
    /// slew = ⌊s · (c_full − c₀)/p_full⌋ (1e-9 counts of slack against representation error).
    pub fn new(cfg: &HwConfig) -> Self {
        let sc = &cfg.setpoints.scaling;
        let l = &cfg.limits;
        let min = l.min_kpa.map(|p| (sc.counts_f64(p) - 1e-9).ceil() as u16);
        let max = l.max_kpa.map(|p| (sc.counts_f64(p) + 1e-9).floor() as u16);
        let mut safe = l.safe_kpa.map(|p| sc.encode(p));
        for i in 0..N_MUSCLES {
            safe[i] = safe[i].clamp(min[i], max[i].max(min[i]));
        }
        Self {
            min,
            max,
            safe,
            slew: (l.slew_kpa_per_cycle * sc.counts_per_kpa() + 1e-9).floor() as u32,
        }
    }

    /// Check a frame of register values about to be written after `prev`: the safe frame is
    /// always allowed; any other must be in range on every channel and within the slew bound of
    /// `prev`. Returns the first violation as text.
    pub fn check(&self, regs: &[u16; N_MUSCLES], prev: &[u16; N_MUSCLES]) -> Result<(), String> {
        if *regs == self.safe {
            return Ok(());
        }
        for i in 0..N_MUSCLES {
            if regs[i] < self.min[i] || regs[i] > self.max[i] {
                return Err(format!(
                    "channel {i}: register value {} outside [{}, {}]",
                    regs[i], self.min[i], self.max[i]
                ));
            }
            let step = u32::from(regs[i].abs_diff(prev[i]));
            if step > self.slew {
                return Err(format!(
                    "channel {i}: register step {} → {} exceeds the slew bound {} counts",
                    prev[i], regs[i], self.slew
                ));
            }
        }
        Ok(())
    }
}

/// The safety supervisor (one per device).
#[derive(Debug, Clone)]
pub struct Supervisor {
    scaling: Scaling,
    min: Pressures,
    max: Pressures,
    counts: CountLimits,
    last_sent: [u16; N_MUSCLES],
    state: SafetyState,
}

impl Supervisor {
    /// A vented supervisor for `cfg` (which must have passed [`HwConfig::validate`]); the last
    /// frame sent is taken to be the safe frame.
    pub fn new(cfg: &HwConfig) -> Self {
        let counts = CountLimits::new(cfg);
        Self {
            scaling: cfg.setpoints.scaling.clone(),
            min: cfg.limits.min_kpa,
            max: cfg.limits.max_kpa,
            last_sent: counts.safe,
            counts,
            state: SafetyState::Vented,
        }
    }

    /// The current state.
    pub fn state(&self) -> &SafetyState {
        &self.state
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<&Fault> {
        match &self.state {
            SafetyState::Faulted(f) => Some(f),
            _ => None,
        }
    }

    /// True when armed.
    pub fn is_armed(&self) -> bool {
        self.state == SafetyState::Armed
    }

    /// The register-level limits.
    pub fn count_limits(&self) -> &CountLimits {
        &self.counts
    }

    /// The register values last handed out for the wire.
    pub fn last_sent(&self) -> [u16; N_MUSCLES] {
        self.last_sent
    }

    /// Arm: vented → armed. Refused while a fault is latched.
    pub fn arm(&mut self) -> Result<(), SafetyError> {
        match &self.state {
            SafetyState::Faulted(f) => Err(SafetyError::Fault(f.clone())),
            _ => {
                self.state = SafetyState::Armed;
                Ok(())
            }
        }
    }

    /// Disarm: armed → vented (a latched fault stays latched).
    pub fn disarm(&mut self) {
        if self.state == SafetyState::Armed {
            self.state = SafetyState::Vented;
        }
    }

    /// Latch `fault` unless one is latched already (the first reason is kept). Returns true when
    /// this call latched it.
    pub fn trip(&mut self, fault: Fault) -> bool {
        if matches!(self.state, SafetyState::Faulted(_)) {
            return false;
        }
        self.state = SafetyState::Faulted(fault);
        true
    }

    /// The explicit operator action after a fault: faulted → vented (not armed). Returns the
    /// fault that was cleared.
    pub fn clear_fault(&mut self) -> Option<Fault> {
        match std::mem::replace(&mut self.state, SafetyState::Vented) {
            SafetyState::Faulted(f) => Some(f),
            other => {
                self.state = other;
                None
            }
        }
    }

    /// The safe frame (the configured safe value on every channel); it becomes the last sent.
    pub fn safe_frame(&mut self) -> Filtered {
        self.last_sent = self.counts.safe;
        let applied = self.counts.safe.map(|c| self.scaling.decode(c));
        Filtered {
            requested: applied,
            applied,
            registers: self.counts.safe,
        }
    }

    /// Filter `cmd` (kPa) as the module doc describes. On success the result becomes the last
    /// frame sent. A non-finite command or a failed register check latches a fault.
    pub fn filter(&mut self, cmd: &Pressures) -> Result<Filtered, SafetyError> {
        match &self.state {
            SafetyState::Armed => {}
            SafetyState::Vented => return Err(SafetyError::NotArmed),
            SafetyState::Faulted(f) => return Err(SafetyError::Fault(f.clone())),
        }
        if let Some(i) = cmd.iter().position(|v| !v.is_finite()) {
            let fault = Fault::new(
                FaultKind::NonFiniteCommand,
                format!("non-finite command on channel {i}: {cmd:?}"),
            );
            self.trip(fault.clone());
            return Err(SafetyError::Fault(fault));
        }
        let mut regs = [0u16; N_MUSCLES];
        for i in 0..N_MUSCLES {
            let p = cmd[i].max(self.min[i]).min(self.max[i]);
            let (lo, hi) = (self.counts.min[i], self.counts.max[i]);
            let c = u32::from(self.scaling.encode(p).clamp(lo, hi));
            let prev = u32::from(self.last_sent[i]);
            let c = c.clamp(
                prev.saturating_sub(self.counts.slew),
                prev + self.counts.slew,
            );
            // In range: prev and the clamped target both lie in [lo, hi] ⊂ u16.
            regs[i] = u16::try_from(c).unwrap_or(hi);
        }
        if let Err(why) = self.counts.check(&regs, &self.last_sent) {
            let fault = Fault::new(FaultKind::EncodedCheck, why);
            self.trip(fault.clone());
            return Err(SafetyError::Fault(fault));
        }
        self.last_sent = regs;
        Ok(Filtered {
            requested: *cmd,
            applied: regs.map(|c| self.scaling.decode(c)),
            registers: regs,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cfg() -> HwConfig {
        let mut c = HwConfig::default();
        c.limits.min_kpa = [0.0, 10.0, 0.0, 0.0, 0.0, 20.0];
        c.limits.max_kpa = [500.0, 600.0, 450.0, 600.0, 300.0, 600.0];
        c.limits.safe_kpa = [0.0, 10.0, 0.0, 0.0, 0.0, 20.0];
        c.limits.slew_kpa_per_cycle = 50.0;
        c.validate().unwrap();
        c
    }

    #[test]
    fn starts_vented_and_needs_an_explicit_arm() {
        let mut s = Supervisor::new(&cfg());
        assert_eq!(s.state(), &SafetyState::Vented);
        assert_eq!(s.filter(&[100.0; 6]), Err(SafetyError::NotArmed));
        s.arm().unwrap();
        assert!(s.filter(&[100.0; 6]).is_ok());
    }

    #[test]
    fn clamps_then_slews_from_the_last_frame_sent() {
        let mut s = Supervisor::new(&cfg());
        s.arm().unwrap();
        let f = s.filter(&[1000.0, -5.0, 30.0, 0.0, 0.0, 0.0]).unwrap();
        // From the safe frame (0, 10, 0, 0, 0, 20): +50 at most; channel 1 clamped to its min 10.
        let want = [50.0, 10.0, 30.0, 0.0, 0.0, 20.0];
        assert_eq!(f.registers, [833, 167, 500, 0, 0, 334]);
        for ((a, w), r) in f.applied.iter().zip(want).zip(f.requested) {
            assert!((a - w).abs() <= 0.04, "{:?}", f.applied);
            assert!(*a >= 0.0 && a - r.max(0.0) <= 50.0);
        }
        for _ in 0..20 {
            s.filter(&[1000.0; 6]).unwrap();
        }
        let f = s.filter(&[1000.0; 6]).unwrap();
        assert_eq!(f.registers, [8333, 10000, 7500, 10000, 5000, 10000]);
        let f = s.filter(&[0.0; 6]).unwrap();
        assert_eq!(f.registers, [7500, 9167, 6667, 9167, 4167, 9167]);
    }

    #[test]
    fn nan_latches_a_fault_and_nothing_rearms_by_itself() {
        let mut s = Supervisor::new(&cfg());
        s.arm().unwrap();
        let err = s.filter(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]).unwrap_err();
        assert!(matches!(
            err,
            SafetyError::Fault(Fault {
                kind: FaultKind::NonFiniteCommand,
                ..
            })
        ));
        assert!(matches!(s.filter(&[10.0; 6]), Err(SafetyError::Fault(_))));
        assert!(s.arm().is_err());
        assert_eq!(s.clear_fault().unwrap().kind, FaultKind::NonFiniteCommand);
        assert_eq!(s.state(), &SafetyState::Vented);
        assert_eq!(s.filter(&[10.0; 6]), Err(SafetyError::NotArmed));
    }

    #[test]
    fn the_first_fault_is_kept() {
        let mut s = Supervisor::new(&cfg());
        assert!(s.trip(Fault::new(FaultKind::Link, "a")));
        assert!(!s.trip(Fault::new(FaultKind::Workspace, "b")));
        assert_eq!(s.fault().unwrap().kind, FaultKind::Link);
    }

    #[test]
    fn the_integer_check_is_independent_of_the_float_path() {
        let c = cfg();
        let lim = CountLimits::new(&c);
        assert_eq!(lim.slew, 833); // ⌊50 · 10000/600⌋
        assert_eq!(lim.min[5], 334); // ⌈20 · 10000/600⌉
        assert_eq!(lim.max[0], 8333);
        let prev = lim.safe;
        let mut regs = prev;
        regs[0] = 833;
        assert!(lim.check(&regs, &prev).is_ok());
        regs[0] = 834;
        assert!(lim.check(&regs, &prev).unwrap_err().contains("slew"));
        regs[0] = 0;
        regs[5] = 0; // below channel 5's minimum of 20 kPa
        assert!(lim.check(&regs, &prev).unwrap_err().contains("outside"));
        // The safe frame is always allowed, from anywhere.
        assert!(lim.check(&lim.safe, &lim.max).is_ok());
    }

    #[derive(Debug, Clone)]
    enum Op {
        Command([f64; 6]),
        Arm,
        Clear,
        Trip,
    }

    fn value() -> impl Strategy<Value = f64> {
        prop_oneof![
            4 => -100.0f64..800.0,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
            1 => Just(1e300),
            1 => Just(-1e300),
            1 => any::<f64>(),
        ]
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            12 => proptest::array::uniform6(value()).prop_map(Op::Command),
            1 => Just(Op::Arm),
            1 => Just(Op::Clear),
            1 => Just(Op::Trip),
        ]
    }

    proptest! {
        /// Every frame that reaches the wire — filtered commands, or the safe frame the device
        /// sends when the filter refuses — is within [min, max] per channel and within the slew
        /// bound of the frame before it (in kPa), or is the safe
        /// frame. No rounding allowance: the decoded values must meet the limits exactly.
        #[test]
        fn every_frame_on_the_wire_is_within_limits_and_slew(ops in proptest::collection::vec(op(), 1..120)) {
            let c = cfg();
            let sc = c.setpoints.scaling.clone();
            let mut s = Supervisor::new(&c);
            let safe = s.count_limits().safe;
            let mut prev = safe;
            for op in ops {
                let frame = match op {
                    Op::Arm => { let _ = s.arm(); continue; }
                    Op::Clear => { s.clear_fault(); continue; }
                    Op::Trip => { s.trip(Fault::new(FaultKind::Link, "test")); continue; }
                    Op::Command(cmd) => match s.filter(&cmd) {
                        Ok(f) => {
                            prop_assert!(cmd.iter().all(|v| v.is_finite()));
                            f.registers
                        }
                        Err(_) => s.safe_frame().registers,
                    },
                };
                if frame != safe {
                    for i in 0..6 {
                        let p = sc.decode(frame[i]);
                        let q = sc.decode(prev[i]);
                        prop_assert!(p >= c.limits.min_kpa[i] - 1e-9 && p <= c.limits.max_kpa[i] + 1e-9,
                            "channel {} at {} kPa", i, p);
                        prop_assert!((p - q).abs() <= c.limits.slew_kpa_per_cycle + 1e-9,
                            "channel {} stepped {} → {}", i, q, p);
                    }
                }
                prev = frame;
            }
        }
    }
}
