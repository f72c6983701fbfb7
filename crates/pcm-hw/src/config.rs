//! The hardware configuration (TOML): serial line, Modbus register map and scaling, limits,
//! watchdogs, the module's own communication watchdog, the tracker, the control period.
//!
//! Every field has a default (a 6-channel analog-output module on slave 1 with 6 pressure-sensor
//! inputs, 0–600 kPa on 0–10000 counts; see `config/hw-example.toml`), unknown keys are
//! rejected, and [`HwConfig::validate`] names the field, the value and what was expected.

use pcm_core::{Position, N_MUSCLES};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Duration;
use thiserror::Error;

/// Errors of loading or validating a hardware config.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read hardware config {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML did not parse or did not match the schema (unknown key, wrong type).
    #[error("hardware config {origin}: {message}")]
    Parse {
        /// The file (or `<string>`).
        origin: String,
        /// The parser's message, which names the key and the line.
        message: String,
    },
    /// A value outside its allowed range.
    #[error("hardware config: `{field}` = {value}: expected {expected}")]
    Invalid {
        /// Dotted path of the field, e.g. `limits.max_kpa[2]`.
        field: String,
        /// The value found.
        value: String,
        /// What was expected.
        expected: String,
    },
}

fn invalid(field: impl Into<String>, value: impl std::fmt::Debug, expected: &str) -> ConfigError {
    ConfigError::Invalid {
        field: field.into(),
        value: format!("{value:?}"),
        expected: expected.to_owned(),
    }
}

/// Serial parity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Parity {
    /// No parity bit (Modbus then asks for 2 stop bits).
    None,
    /// Even parity (the Modbus RTU default).
    Even,
    /// Odd parity.
    Odd,
}

/// The serial line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SerialConfig {
    /// Device path, e.g. `/dev/ttyUSB0` (or the pseudo-terminal `pcm run-hw emulate` prints).
    pub port: String,
    /// Baud rate.
    pub baud: u32,
    /// Parity.
    pub parity: Parity,
    /// Data bits (7 or 8; Modbus RTU uses 8).
    pub data_bits: u8,
    /// Stop bits (1 or 2).
    pub stop_bits: u8,
}

impl Default for SerialConfig {
    fn default() -> Self {
        Self {
            port: "/dev/ttyUSB0".into(),
            baud: 115_200,
            parity: Parity::Even,
            data_bits: 8,
            stop_bits: 1,
        }
    }
}

impl SerialConfig {
    /// Bits per character on the wire: start + data + parity + stop.
    pub fn bits_per_char(&self) -> u32 {
        1 + u32::from(self.data_bits)
            + u32::from(self.parity != Parity::None)
            + u32::from(self.stop_bits)
    }
}

/// Request timing of the Modbus client.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    /// Time to wait for a reply to one request, in ms.
    pub request_timeout_ms: u64,
    /// How many times a request is repeated after a timeout, CRC error or mismatched reply
    /// (0 = no retry). Exception replies are never retried.
    pub retries: u32,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            request_timeout_ms: 30,
            retries: 1,
        }
    }
}

impl BusConfig {
    /// The per-request timeout.
    pub fn timeout(&self) -> Duration {
        Duration::from_millis(self.request_timeout_ms)
    }
}

/// Linear scaling between register counts and kPa: counts = c₀ + p · (c_full − c₀) / p_full.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scaling {
    /// Register value at 0 kPa (c₀).
    pub counts_at_zero: u16,
    /// Register value at `full_kpa` (c_full > c₀).
    pub counts_at_full: u16,
    /// Pressure at `counts_at_full`, in kPa (p_full).
    pub full_kpa: f64,
}

impl Default for Scaling {
    fn default() -> Self {
        Self {
            counts_at_zero: 0,
            counts_at_full: 10_000,
            full_kpa: 600.0,
        }
    }
}

impl Scaling {
    /// Counts per kPa: (c_full − c₀) / p_full.
    pub fn counts_per_kpa(&self) -> f64 {
        (f64::from(self.counts_at_full) - f64::from(self.counts_at_zero)) / self.full_kpa
    }

    /// Real-valued count for `kpa`: c₀ + p · (c_full − c₀) / p_full (not rounded).
    pub fn counts_f64(&self, kpa: f64) -> f64 {
        f64::from(self.counts_at_zero) + kpa * self.counts_per_kpa()
    }

    /// The register value for `kpa`: the nearest count, saturated to 0..=65535 (NaN gives 0,
    /// but the safety filter never passes NaN here).
    pub fn encode(&self, kpa: f64) -> u16 {
        // `as` saturates and maps NaN to 0.
        self.counts_f64(kpa).round() as u16
    }

    /// The pressure of a register value: p = (c − c₀) · p_full / (c_full − c₀).
    pub fn decode(&self, counts: u16) -> f64 {
        (f64::from(counts) - f64::from(self.counts_at_zero)) / self.counts_per_kpa()
    }

    fn validate(&self, section: &str) -> Result<(), ConfigError> {
        if !(self.full_kpa.is_finite() && self.full_kpa > 0.0) {
            return Err(invalid(
                format!("{section}.full_kpa"),
                self.full_kpa,
                "a finite pressure > 0 kPa",
            ));
        }
        if self.counts_at_full <= self.counts_at_zero {
            return Err(invalid(
                format!("{section}.counts_at_full"),
                self.counts_at_full,
                "a register value greater than counts_at_zero",
            ));
        }
        Ok(())
    }
}

/// How set-points are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WriteFunction {
    /// 0x10 write multiple registers: all six channels in one frame (preferred).
    WriteMultiple,
    /// 0x06 write single register, six frames per cycle (for modules without 0x10).
    WriteSingle,
}

/// The six set-point channels (holding registers), in muscle order u11..u23.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SetpointMap {
    /// Slave id of the analog-output module.
    pub slave: u8,
    /// Holding register of channel u11; u12..u23 follow consecutively.
    pub start_register: u16,
    /// Write function.
    pub write: WriteFunction,
    /// Scaling of the set-point registers.
    pub scaling: Scaling,
}

impl Default for SetpointMap {
    fn default() -> Self {
        Self {
            slave: 1,
            start_register: 0x0000,
            write: WriteFunction::WriteMultiple,
            scaling: Scaling::default(),
        }
    }
}

/// Which register table holds the sensor values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegisterKind {
    /// Input registers, read with 0x04 (the usual place for analog inputs).
    Input,
    /// Holding registers, read with 0x03.
    Holding,
}

/// The six pressure-sensor inputs, in muscle order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorMap {
    /// Slave id of the input module (may equal the output module's).
    pub slave: u8,
    /// Register table.
    pub kind: RegisterKind,
    /// Register of sensor u11; u12..u23 follow consecutively.
    pub start_register: u16,
    /// Scaling of the sensor registers.
    pub scaling: Scaling,
}

impl Default for SensorMap {
    fn default() -> Self {
        Self {
            slave: 1,
            kind: RegisterKind::Input,
            start_register: 0x0000,
            scaling: Scaling::default(),
        }
    }
}

/// Pressure limits applied by the safety supervisor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Absolute upper pressure p_max (kPa); every channel's max must be ≤ this.
    pub p_max_kpa: f64,
    /// Lowest allowed set-point per channel (kPa).
    pub min_kpa: [f64; N_MUSCLES],
    /// Highest allowed set-point per channel (kPa), ≤ p_max_kpa.
    pub max_kpa: [f64; N_MUSCLES],
    /// Largest change of a set-point from one cycle to the next (kPa per control period).
    pub slew_kpa_per_cycle: f64,
    /// The safe state per channel (kPa); 0 = vented. Must lie in [min, max].
    pub safe_kpa: [f64; N_MUSCLES],
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            p_max_kpa: 600.0,
            min_kpa: [0.0; N_MUSCLES],
            max_kpa: [600.0; N_MUSCLES],
            slew_kpa_per_cycle: 100.0,
            safe_kpa: [0.0; N_MUSCLES],
        }
    }
}

/// The supervisor's watchdogs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WatchdogConfig {
    /// Fault when no new command arrived within this many control periods while armed.
    pub command_deadline_periods: u32,
    /// Fault when the tracker delivered no new (advancing-timestamp) frame for this long, in ms.
    pub tracker_stale_ms: u64,
    /// Fault after this many consecutive invalid tracker frames (valid flag false, NaN, garbage).
    pub tracker_invalid_frames: u32,
    /// Measured pressure may differ from the set-point sent by at most this much (kPa) ...
    pub readback_tolerance_kpa: f64,
    /// ... for at most this many consecutive periods (the valves lag behind their set-points).
    pub readback_periods: u32,
    /// Lower corner of the allowed workspace box (mm).
    pub workspace_min_mm: Position,
    /// Upper corner of the allowed workspace box (mm).
    pub workspace_max_mm: Position,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            command_deadline_periods: 3,
            tracker_stale_ms: 300,
            tracker_invalid_frames: 1,
            readback_tolerance_kpa: 100.0,
            readback_periods: 10,
            workspace_min_mm: [-300.0, -300.0, 550.0],
            workspace_max_mm: [300.0, 300.0, 900.0],
        }
    }
}

/// The I/O module's own communication watchdog: when the module hears no valid frame for
/// `timeout_ms`, it sets its outputs to the values in its fault-state registers. pcm writes the
/// timeout and the safe values (the encoded `limits.safe_kpa`) there when it configures the
/// device, so a dead PC also vents.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModuleWatchdog {
    /// Whether the module has such a watchdog (and pcm should configure it).
    pub enabled: bool,
    /// Holding register of the watchdog timeout (on the set-point slave).
    pub timeout_register: u16,
    /// Timeout written there, in ms (the register unit of most modules; scale in the module
    /// otherwise).
    pub timeout_ms: u16,
    /// First of six holding registers with the fault-state output values.
    pub safe_value_register: u16,
}

impl Default for ModuleWatchdog {
    fn default() -> Self {
        Self {
            enabled: true,
            timeout_register: 0x0100,
            timeout_ms: 500,
            safe_value_register: 0x0110,
        }
    }
}

/// Datagram format of the tracker.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrackerFormat {
    /// `{"t": s, "x": mm, "y": mm, "z": mm, "valid": bool}`.
    Json,
    /// `t,x,y,z,valid` (valid: 1/0/true/false).
    Csv,
    /// JSON when the datagram starts with `{`, CSV otherwise.
    Auto,
}

/// The position tracker (camera, motion capture) over UDP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Address the driver listens on, e.g. `127.0.0.1:9870`.
    pub bind: String,
    /// Datagram format.
    pub format: TrackerFormat,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:9870".into(),
            format: TrackerFormat::Auto,
        }
    }
}

/// The control loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Control period in ms (SPEC: 100 ms).
    pub period_ms: f64,
    /// Control periods a `reset` waits at its pressures for the arm to settle.
    pub settle_periods: u32,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            period_ms: 100.0,
            settle_periods: 20,
        }
    }
}

impl ControlConfig {
    /// The control period.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.period_ms / 1e3)
    }
}

/// The whole hardware configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct HwConfig {
    /// Serial line.
    pub serial: SerialConfig,
    /// Request timing.
    pub bus: BusConfig,
    /// Set-point registers.
    pub setpoints: SetpointMap,
    /// Pressure-sensor registers.
    pub sensors: SensorMap,
    /// Pressure limits.
    pub limits: Limits,
    /// Supervisor watchdogs.
    pub watchdog: WatchdogConfig,
    /// The module's own communication watchdog.
    pub module_watchdog: ModuleWatchdog,
    /// Position tracker.
    pub tracker: TrackerConfig,
    /// Control loop.
    pub control: ControlConfig,
}

fn check_slave(field: &str, slave: u8) -> Result<(), ConfigError> {
    if (1..=247).contains(&slave) {
        Ok(())
    } else {
        Err(invalid(field, slave, "a Modbus slave id in 1..=247"))
    }
}

fn check_block(field: &str, start: u16, n: usize) -> Result<(), ConfigError> {
    if usize::from(start) + n > 0x1_0000 {
        Err(invalid(
            field,
            start,
            "a start register leaving room for 6 consecutive registers (≤ 0xFFFA)",
        ))
    } else {
        Ok(())
    }
}

fn in_block(reg: u16, start: u16) -> bool {
    (usize::from(start)..usize::from(start) + N_MUSCLES).contains(&usize::from(reg))
}

fn overlaps(a: u16, b: u16, n: usize) -> bool {
    let (a, b) = (usize::from(a), usize::from(b));
    a < b + n && b < a + n
}

impl HwConfig {
    /// Parse TOML text (`origin` names the source in errors) and validate it.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: HwConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_owned(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Read, parse and validate a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The control period in s.
    pub fn dt_s(&self) -> f64 {
        self.control.period_ms / 1e3
    }

    /// Check every field; the error names the first offending one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let s = &self.serial;
        if s.port.is_empty() {
            return Err(invalid("serial.port", &s.port, "a device path"));
        }
        if s.baud == 0 {
            return Err(invalid("serial.baud", s.baud, "a baud rate > 0"));
        }
        if !matches!(s.data_bits, 7 | 8) {
            return Err(invalid("serial.data_bits", s.data_bits, "7 or 8"));
        }
        if !matches!(s.stop_bits, 1 | 2) {
            return Err(invalid("serial.stop_bits", s.stop_bits, "1 or 2"));
        }
        let b = &self.bus;
        if !(1..=10_000).contains(&b.request_timeout_ms) {
            return Err(invalid(
                "bus.request_timeout_ms",
                b.request_timeout_ms,
                "1..=10000 ms",
            ));
        }
        if b.retries > 10 {
            return Err(invalid("bus.retries", b.retries, "0..=10"));
        }
        check_slave("setpoints.slave", self.setpoints.slave)?;
        check_slave("sensors.slave", self.sensors.slave)?;
        check_block(
            "setpoints.start_register",
            self.setpoints.start_register,
            N_MUSCLES,
        )?;
        check_block(
            "sensors.start_register",
            self.sensors.start_register,
            N_MUSCLES,
        )?;
        self.setpoints.scaling.validate("setpoints.scaling")?;
        self.sensors.scaling.validate("sensors.scaling")?;
        self.validate_limits()?;
        self.validate_watchdogs()?;
        let m = &self.module_watchdog;
        if m.enabled {
            if m.timeout_ms == 0 {
                return Err(invalid(
                    "module_watchdog.timeout_ms",
                    m.timeout_ms,
                    "> 0 ms",
                ));
            }
            check_block(
                "module_watchdog.safe_value_register",
                m.safe_value_register,
                N_MUSCLES,
            )?;
            let sp = self.setpoints.start_register;
            if overlaps(sp, m.safe_value_register, N_MUSCLES) {
                return Err(invalid(
                    "module_watchdog.safe_value_register",
                    m.safe_value_register,
                    "registers not overlapping the set-point block",
                ));
            }
            if in_block(m.timeout_register, sp)
                || in_block(m.timeout_register, m.safe_value_register)
            {
                return Err(invalid(
                    "module_watchdog.timeout_register",
                    m.timeout_register,
                    "a register outside the set-point and safe-value blocks",
                ));
            }
        }
        if self.tracker.bind.parse::<std::net::SocketAddr>().is_err() {
            return Err(invalid(
                "tracker.bind",
                &self.tracker.bind,
                "an address:port such as 127.0.0.1:9870",
            ));
        }
        let c = &self.control;
        if !(c.period_ms.is_finite() && (1.0..=10_000.0).contains(&c.period_ms)) {
            return Err(invalid("control.period_ms", c.period_ms, "1..=10000 ms"));
        }
        Ok(())
    }

    fn validate_limits(&self) -> Result<(), ConfigError> {
        let l = &self.limits;
        if !(l.p_max_kpa.is_finite() && l.p_max_kpa > 0.0) {
            return Err(invalid(
                "limits.p_max_kpa",
                l.p_max_kpa,
                "a finite pressure > 0 kPa",
            ));
        }
        let full = self.setpoints.scaling.full_kpa;
        for i in 0..N_MUSCLES {
            let (lo, hi, safe) = (l.min_kpa[i], l.max_kpa[i], l.safe_kpa[i]);
            if !(lo.is_finite() && lo >= 0.0) {
                return Err(invalid(
                    format!("limits.min_kpa[{i}]"),
                    lo,
                    "a finite pressure ≥ 0",
                ));
            }
            if !(hi.is_finite() && hi >= lo && hi <= l.p_max_kpa) {
                return Err(invalid(
                    format!("limits.max_kpa[{i}]"),
                    hi,
                    "a finite pressure in [min_kpa, p_max_kpa]",
                ));
            }
            if hi > full {
                return Err(invalid(
                    format!("limits.max_kpa[{i}]"),
                    hi,
                    "at most setpoints.scaling.full_kpa (the register range must cover the limit)",
                ));
            }
            if !(safe.is_finite() && safe >= lo && safe <= hi) {
                return Err(invalid(
                    format!("limits.safe_kpa[{i}]"),
                    safe,
                    "a finite pressure in [min_kpa, max_kpa] (0 = vent)",
                ));
            }
        }
        let slew = l.slew_kpa_per_cycle;
        if !(slew.is_finite() && slew > 0.0) {
            return Err(invalid(
                "limits.slew_kpa_per_cycle",
                slew,
                "a finite pressure step > 0 kPa",
            ));
        }
        // At least one count of motion per cycle, so the filter can move at all.
        if slew * self.setpoints.scaling.counts_per_kpa() < 1.0 {
            return Err(invalid(
                "limits.slew_kpa_per_cycle",
                slew,
                "at least one register count per cycle",
            ));
        }
        Ok(())
    }

    fn validate_watchdogs(&self) -> Result<(), ConfigError> {
        let w = &self.watchdog;
        if w.command_deadline_periods == 0 {
            return Err(invalid(
                "watchdog.command_deadline_periods",
                w.command_deadline_periods,
                "≥ 1 period",
            ));
        }
        if w.tracker_stale_ms == 0 {
            return Err(invalid(
                "watchdog.tracker_stale_ms",
                w.tracker_stale_ms,
                "> 0 ms",
            ));
        }
        if w.tracker_invalid_frames == 0 {
            return Err(invalid(
                "watchdog.tracker_invalid_frames",
                w.tracker_invalid_frames,
                "≥ 1 frame",
            ));
        }
        if !(w.readback_tolerance_kpa.is_finite() && w.readback_tolerance_kpa > 0.0) {
            return Err(invalid(
                "watchdog.readback_tolerance_kpa",
                w.readback_tolerance_kpa,
                "a finite pressure > 0 kPa",
            ));
        }
        if w.readback_periods == 0 {
            return Err(invalid(
                "watchdog.readback_periods",
                w.readback_periods,
                "≥ 1",
            ));
        }
        for k in 0..3 {
            let (lo, hi) = (w.workspace_min_mm[k], w.workspace_max_mm[k]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(invalid(
                    format!("watchdog.workspace_max_mm[{k}]"),
                    hi,
                    "finite corners with workspace_min_mm < workspace_max_mm",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_round_trips_through_toml() {
        let cfg = HwConfig::default();
        cfg.validate().unwrap();
        let text = toml::to_string(&cfg).unwrap();
        assert_eq!(HwConfig::from_toml_str(&text, "t").unwrap(), cfg);
    }

    #[test]
    fn the_shipped_example_parses_and_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/hw-example.toml");
        let cfg = HwConfig::load(&path).unwrap();
        // The example documents the defaults: they must agree.
        assert_eq!(cfg, HwConfig::default());
    }

    #[test]
    fn unknown_keys_are_rejected_with_their_name() {
        let err = HwConfig::from_toml_str("[limits]\nmax_pressure = 3\n", "f.toml").unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("max_pressure") && msg.contains("f.toml"),
            "{msg}"
        );
    }

    #[test]
    fn out_of_range_values_name_the_field() {
        let cases = [
            (
                "[limits]\nmax_kpa = [600, 600, 700, 600, 600, 600]\n",
                "limits.max_kpa[2]",
            ),
            (
                "[limits]\nsafe_kpa = [0, 0, 0, 0, 0, -1]\n",
                "limits.safe_kpa[5]",
            ),
            (
                "[limits]\nslew_kpa_per_cycle = 0.0\n",
                "limits.slew_kpa_per_cycle",
            ),
            ("[setpoints]\nslave = 0\n", "setpoints.slave"),
            (
                "[sensors.scaling]\ncounts_at_full = 0\n",
                "sensors.scaling.counts_at_full",
            ),
            ("[control]\nperiod_ms = 0.0\n", "control.period_ms"),
            ("[tracker]\nbind = \"nowhere\"\n", "tracker.bind"),
            ("[bus]\nretries = 99\n", "bus.retries"),
            ("[serial]\nstop_bits = 3\n", "serial.stop_bits"),
            (
                "[module_watchdog]\nsafe_value_register = 2\n",
                "module_watchdog.safe_value_register",
            ),
            (
                "[watchdog]\nworkspace_min_mm = [0, 0, 900]\n",
                "watchdog.workspace_max_mm[2]",
            ),
        ];
        for (text, field) in cases {
            let msg = HwConfig::from_toml_str(text, "t").unwrap_err().to_string();
            assert!(msg.contains(field), "{text}: {msg}");
        }
    }

    #[test]
    fn scaling_maps_counts_and_kpa_both_ways() {
        let s = Scaling {
            counts_at_zero: 4000,
            counts_at_full: 20_000,
            full_kpa: 800.0,
        };
        assert_eq!(s.encode(0.0), 4000);
        assert_eq!(s.encode(800.0), 20_000);
        assert_eq!(s.encode(400.0), 12_000);
        assert!((s.decode(12_000) - 400.0).abs() < 1e-12);
        assert_eq!(s.encode(f64::NAN), 0);
        assert_eq!(s.encode(1e12), u16::MAX);
    }

    #[test]
    fn bits_per_char() {
        assert_eq!(SerialConfig::default().bits_per_char(), 11);
    }
}
