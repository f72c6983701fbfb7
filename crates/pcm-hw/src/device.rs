//! The device: lifecycle, the read/write cycle behind the safety supervisor, the watchdogs, the
//! safe state, MCAP logging, and a [`Dynamics`] implementation so the environment and policies
//! run on the arm unchanged.
//!
//! Lifecycle (after ros2_control): [`Device::open`] (unconfigured: port and tracker open,
//! nothing written) → [`Device::configure`] (the module's communication watchdog is set to the
//! safe values, the set-points are vented and verified by read-back) → [`Device::arm`] (explicit;
//! needs a fresh valid tracker frame) → [`Device::cycle`] once per control period →
//! [`Device::disarm`] / [`Device::close`]. Dropping the device vents it too.
//!
//! One cycle: (1) interrupt/panic flags and the command deadline; (2) the command through the
//! [`Supervisor`] (or the safe frame when not armed); (3) the set-point write; (4) the pressure
//! sensors (read-back check); (5) the tracker (staleness, validity, workspace box). A fault at any
//! step sends the safe frame in the same cycle and verifies it by reading the set-point
//! registers back; the fault and its reason go to `/pcm/safety`.

use crate::client::{FrameDir, ModbusClient, ModbusError};
use crate::config::{HwConfig, RegisterKind, WriteFunction};
use crate::rtu;
use crate::supervisor::{Fault, FaultKind, Filtered, SafetyError, SafetyState, Supervisor};
use crate::tracker::{TrackerError, TrackerHealth, UdpTracker};
use crate::transport::{open_serial, Transport};
use pcm_core::{Dynamics, DynamicsError, Position, Pressures, N_MUSCLES};
use pcm_log::{CommandMsg, Logger, PositionMsg, PositionSource, SafetyKind, SafetyMsg};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use thiserror::Error;

/// Errors of the device API (faults during cycles are not errors: they are latched and reported
/// in [`CycleReport`]).
#[derive(Debug, Error)]
pub enum DeviceError {
    /// Invalid configuration.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The serial port could not be opened.
    #[error("{0}")]
    Open(std::io::Error),
    /// The tracker socket.
    #[error(transparent)]
    Tracker(#[from] TrackerError),
    /// A Modbus transaction failed outside a cycle (configure, check).
    #[error(transparent)]
    Modbus(#[from] ModbusError),
    /// The registers read back differ from what was written.
    #[error("read-back of {what}: wrote {wrote:?}, read {read:?}")]
    Readback {
        /// Which registers.
        what: &'static str,
        /// Written.
        wrote: Vec<u16>,
        /// Read.
        read: Vec<u16>,
    },
    /// Arming refused.
    #[error("cannot arm: {0}")]
    Arm(String),
    /// The safety supervisor refused.
    #[error(transparent)]
    Safety(#[from] SafetyError),
    /// The MCAP log failed.
    #[error(transparent)]
    Log(#[from] pcm_log::LogError),
}

/// Why a [`Dynamics`] call on the device failed: the typed source of the
/// [`DynamicsError::Backend`] it returns, so a caller (the environment, fine-tuning) can tell
/// "vented after a fault" from "no tracker frame" with [`DynamicsError::backend`].
#[derive(Debug, Clone, PartialEq, Error)]
pub enum StepError {
    /// The device was not armed (and no fault latched): nothing was written.
    #[error("hardware not armed")]
    NotArmed,
    /// The device is in the safe state after `fault` (vented, verified by read-back where the
    /// link allowed it); it stays there until re-armed explicitly.
    #[error("hardware in the safe state after a fault: {0}")]
    Vented(Fault),
    /// This very step tripped `fault`: the arm was vented.
    #[error("hardware fault, safe state commanded (its read-back is on /pcm/safety): {0}")]
    Faulted(Fault),
    /// The step ran but the tracker gave no fresh position for it.
    #[error("no fresh tracker position")]
    NoPosition,
}

/// What one cycle did.
#[derive(Debug, Clone, PartialEq)]
pub struct CycleReport {
    /// Cycle number (from 1).
    pub cycle: u64,
    /// Time since the device was opened, in s.
    pub t_s: f64,
    /// The supervisor's state after the cycle.
    pub state: SafetyState,
    /// The command requested this cycle, if any.
    pub requested: Option<Pressures>,
    /// The set-points sent (kPa, decoded from the registers).
    pub applied: Pressures,
    /// The set-point registers sent.
    pub registers: [u16; N_MUSCLES],
    /// Whether the set-point write succeeded.
    pub written: bool,
    /// Measured pressures (kPa), when the read succeeded.
    pub pressures: Option<Pressures>,
    /// Newest valid tracker position (mm), when fresh.
    pub position: Option<Position>,
    /// The fault latched in this cycle, if one was.
    pub new_fault: Option<Fault>,
}

/// Result of [`Device::check`].
#[derive(Debug, Clone, PartialEq)]
pub struct CheckReport {
    /// Set-point registers read back.
    pub setpoint_registers: Vec<u16>,
    /// Set-points decoded (kPa).
    pub setpoints_kpa: Vec<f64>,
    /// Pressure sensors (kPa).
    pub pressures_kpa: Vec<f64>,
    /// Tracker position, if a fresh valid frame arrived.
    pub position: Option<Position>,
    /// The tracker's health as text.
    pub tracker: String,
    /// Round-trip time of the sensor read.
    pub round_trip: Duration,
}

/// The arm behind a Modbus RTU valve bus and a UDP tracker.
pub struct Device<T: Transport = serialport::TTYPort> {
    cfg: HwConfig,
    client: ModbusClient<T>,
    sup: Supervisor,
    tracker: UdpTracker,
    log: Option<Logger>,
    start: Instant,
    cycle: u64,
    configured: bool,
    last_request: Option<Pressures>,
    last_command_at: Instant,
    mismatch_run: u32,
    next_due: Option<Instant>,
    interrupt: Option<&'static AtomicBool>,
    history: Vec<SafetyMsg>,
    last_position: Option<Position>,
    log_error: Option<String>,
    last_report: Option<CycleReport>,
}

fn ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

impl Device<serialport::TTYPort> {
    /// Validate `cfg`, open its serial port and bind its tracker socket. Nothing is written yet:
    /// call [`Device::configure`]. `log` receives everything the device does.
    pub fn open(cfg: &HwConfig, log: Option<Logger>) -> Result<Self, DeviceError> {
        cfg.validate()?;
        let port = open_serial(&cfg.serial).map_err(DeviceError::Open)?;
        let tracker = UdpTracker::bind(&cfg.tracker.bind, cfg.tracker.format)?;
        Ok(Self::with_transport(cfg, port, tracker, log))
    }
}

impl<T: Transport> Device<T> {
    /// A device over any transport (tests, other links). `cfg` must be valid.
    pub fn with_transport(
        cfg: &HwConfig,
        transport: T,
        tracker: UdpTracker,
        log: Option<Logger>,
    ) -> Self {
        let silence = rtu::inter_frame_silence(cfg.serial.baud, cfg.serial.bits_per_char());
        Self {
            client: ModbusClient::new(transport, cfg.bus.timeout(), cfg.bus.retries, silence),
            sup: Supervisor::new(cfg),
            tracker,
            log,
            start: Instant::now(),
            cycle: 0,
            configured: false,
            last_request: None,
            last_command_at: Instant::now(),
            mismatch_run: 0,
            next_due: None,
            interrupt: None,
            history: Vec::new(),
            last_position: None,
            log_error: None,
            last_report: None,
            cfg: cfg.clone(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &HwConfig {
        &self.cfg
    }

    /// The supervisor's state.
    pub fn state(&self) -> &SafetyState {
        self.sup.state()
    }

    /// What the last cycle did.
    pub fn last_report(&self) -> Option<&CycleReport> {
        self.last_report.as_ref()
    }

    /// Every safety message so far (state changes, faults, verifications).
    pub fn safety_history(&self) -> &[SafetyMsg] {
        &self.history
    }

    /// Modbus counters.
    pub fn bus_stats(&self) -> crate::client::ClientStats {
        self.client.stats()
    }

    /// Send an armed device to the safe state when `flag` becomes true (the binary's stop flag:
    /// `pcm_signal::install()`, set by SIGINT, SIGTERM or SIGHUP).
    pub fn set_interrupt_flag(&mut self, flag: &'static AtomicBool) {
        self.interrupt = Some(flag);
    }

    /// The MCAP logger, e.g. to add targets or episodes.
    pub fn logger(&mut self) -> Option<&mut Logger> {
        self.log.as_mut()
    }

    /// Take the logger out (to finish it).
    pub fn take_logger(&mut self) -> Option<Logger> {
        self.log.take()
    }

    /// The device's log clock: ns since [`Device::open`] (what every message it logs carries).
    pub fn t_ns(&self) -> u64 {
        ns(self.start.elapsed())
    }

    fn safety(&mut self, kind: SafetyKind, from: Option<&str>, to: &str, reason: String) {
        let msg = SafetyMsg {
            kind,
            from: from.map(str::to_owned),
            to: to.to_owned(),
            reason,
        };
        let t = self.t_ns();
        if let Some(log) = self.log.as_mut() {
            if let Err(e) = log.safety(t, &msg) {
                // Nothing more can be logged; keep the record in memory.
                self.history.push(SafetyMsg {
                    kind: SafetyKind::Info,
                    from: None,
                    to: "log".into(),
                    reason: format!("log write failed: {e}"),
                });
                self.log = None;
            }
        }
        self.history.push(msg);
    }

    fn flush_raw(&mut self) {
        let frames = self.client.drain_raw();
        let Some(log) = self.log.as_mut() else {
            return;
        };
        for f in frames {
            let dir = match f.dir {
                FrameDir::Tx => pcm_log::Direction::Tx,
                FrameDir::Rx => pcm_log::Direction::Rx,
            };
            let t = ns(f.at.saturating_duration_since(self.start));
            if log.raw_frame(t, dir, &f.bytes).is_err() {
                break;
            }
        }
    }

    fn write_setpoints(&mut self, regs: &[u16; N_MUSCLES]) -> Result<(), ModbusError> {
        let sp = &self.cfg.setpoints;
        match sp.write {
            WriteFunction::WriteMultiple => {
                self.client
                    .write_multiple(sp.slave, sp.start_register, regs)
            }
            WriteFunction::WriteSingle => {
                for (i, r) in regs.iter().enumerate() {
                    self.client
                        .write_single(sp.slave, sp.start_register + i as u16, *r)?;
                }
                Ok(())
            }
        }
    }

    fn read_setpoints(&mut self) -> Result<Vec<u16>, ModbusError> {
        let sp = &self.cfg.setpoints;
        self.client
            .read_holding(sp.slave, sp.start_register, N_MUSCLES as u16)
    }

    fn read_pressures(&mut self) -> Result<Pressures, ModbusError> {
        let s = &self.cfg.sensors;
        let v = match s.kind {
            RegisterKind::Input => self.client.read_input(s.slave, s.start_register, 6)?,
            RegisterKind::Holding => self.client.read_holding(s.slave, s.start_register, 6)?,
        };
        let mut p = [0.0; N_MUSCLES];
        for (i, c) in v.iter().enumerate().take(N_MUSCLES) {
            p[i] = s.scaling.decode(*c);
        }
        Ok(p)
    }

    /// Write the safe frame and verify it by reading the set-points back.
    fn vent_and_verify(&mut self) -> Result<(), DeviceError> {
        let safe = self.sup.safe_frame();
        let mut last = None;
        for _ in 0..=self.cfg.bus.retries {
            match self.write_setpoints(&safe.registers) {
                Ok(()) => {
                    last = None;
                    break;
                }
                Err(e) => last = Some(e),
            }
        }
        if let Some(e) = last {
            return Err(e.into());
        }
        let read = self.read_setpoints()?;
        if read != safe.registers {
            return Err(DeviceError::Readback {
                what: "safe set-points",
                wrote: safe.registers.to_vec(),
                read,
            });
        }
        Ok(())
    }

    /// Latch `fault` (if none is latched), go to the safe state, verify it, log all of it.
    fn enter_safe_state(&mut self, fault: Fault) {
        let from = self.sup.state().name();
        if !self.sup.trip(fault.clone()) {
            return;
        }
        self.safety(SafetyKind::Fault, Some(from), "faulted", fault.to_string());
        self.verify_vent("after fault");
    }

    fn verify_vent(&mut self, when: &str) {
        let t = self.sup.last_sent();
        match self.vent_and_verify() {
            Ok(()) => self.safety(
                SafetyKind::Info,
                None,
                self.sup.state().name(),
                format!(
                    "safe state {when} verified by read-back: set-points {:?}",
                    self.sup.last_sent()
                ),
            ),
            Err(e) => {
                let wd = &self.cfg.module_watchdog;
                let fallback = if wd.enabled {
                    format!("; relying on the module watchdog ({} ms)", wd.timeout_ms)
                } else {
                    String::new()
                };
                self.safety(
                    SafetyKind::Fault,
                    None,
                    self.sup.state().name(),
                    format!("safe state {when} NOT verified (last frame {t:?}): {e}{fallback}"),
                );
            }
        }
        self.flush_raw();
    }

    /// Configure: set the module's communication watchdog to the safe values, vent, verify.
    pub fn configure(&mut self) -> Result<(), DeviceError> {
        let safe = self.sup.count_limits().safe;
        let wd = self.cfg.module_watchdog.clone();
        let slave = self.cfg.setpoints.slave;
        let result = (|| -> Result<(), DeviceError> {
            if wd.enabled {
                match self.cfg.setpoints.write {
                    WriteFunction::WriteMultiple => {
                        self.client
                            .write_multiple(slave, wd.safe_value_register, &safe)?
                    }
                    WriteFunction::WriteSingle => {
                        for (i, v) in safe.iter().enumerate() {
                            self.client.write_single(
                                slave,
                                wd.safe_value_register + i as u16,
                                *v,
                            )?;
                        }
                    }
                }
                let read =
                    self.client
                        .read_holding(slave, wd.safe_value_register, N_MUSCLES as u16)?;
                if read != safe {
                    return Err(DeviceError::Readback {
                        what: "module watchdog safe values",
                        wrote: safe.to_vec(),
                        read,
                    });
                }
                self.client
                    .write_single(slave, wd.timeout_register, wd.timeout_ms)?;
            }
            self.vent_and_verify()
        })();
        self.flush_raw();
        result?;
        self.configured = true;
        self.safety(
            SafetyKind::StateChange,
            Some("unconfigured"),
            "vented",
            format!(
                "configured: set-points vented and verified{}",
                if wd.enabled {
                    format!(", module watchdog {} ms to the safe values", wd.timeout_ms)
                } else {
                    String::new()
                }
            ),
        );
        Ok(())
    }

    /// Arm (explicitly): needs a configured device, no latched fault and a fresh valid tracker
    /// frame inside the workspace.
    pub fn arm(&mut self) -> Result<(), DeviceError> {
        if !self.configured {
            return Err(DeviceError::Arm("not configured".into()));
        }
        if let Some(f) = self.sup.fault() {
            return Err(DeviceError::Arm(format!(
                "fault latched ({f}); clear it explicitly first"
            )));
        }
        self.tracker.poll()?;
        match self.tracker_health() {
            TrackerHealth::Ok(s) => {
                if let Some(why) = self.outside_workspace(&s.pos) {
                    return Err(DeviceError::Arm(why));
                }
            }
            other => return Err(DeviceError::Arm(format!("tracker not healthy: {other:?}"))),
        }
        self.sup.arm()?;
        self.last_command_at = Instant::now();
        self.last_request = None;
        self.mismatch_run = 0;
        self.safety(
            SafetyKind::StateChange,
            Some("vented"),
            "armed",
            "armed by the user".into(),
        );
        Ok(())
    }

    /// Clear a latched fault (the explicit operator action); the device stays vented.
    pub fn clear_fault(&mut self) -> Option<Fault> {
        let f = self.sup.clear_fault()?;
        self.safety(
            SafetyKind::StateChange,
            Some("faulted"),
            "vented",
            format!("fault cleared by the user: {f}"),
        );
        Some(f)
    }

    /// Disarm: vent and verify.
    pub fn disarm(&mut self) {
        if self.sup.is_armed() {
            self.sup.disarm();
            self.safety(
                SafetyKind::StateChange,
                Some("armed"),
                "vented",
                "disarmed by the user".into(),
            );
        }
        self.verify_vent("after disarm");
    }

    fn tracker_health(&self) -> TrackerHealth {
        let w = &self.cfg.watchdog;
        self.tracker.health(
            Instant::now(),
            Duration::from_millis(w.tracker_stale_ms),
            w.tracker_invalid_frames,
        )
    }

    fn outside_workspace(&self, p: &Position) -> Option<String> {
        let w = &self.cfg.watchdog;
        (0..3)
            .find(|&k| !(p[k] >= w.workspace_min_mm[k] && p[k] <= w.workspace_max_mm[k]))
            .map(|k| {
                format!(
                    "position {p:?} mm outside the workspace box on axis {} ([{}, {}])",
                    ["x", "y", "z"][k],
                    w.workspace_min_mm[k],
                    w.workspace_max_mm[k]
                )
            })
    }

    fn link_fault(e: &ModbusError, what: &str) -> Fault {
        let kind = match e {
            ModbusError::Exception { .. } => FaultKind::Exception,
            _ => FaultKind::Link,
        };
        Fault::new(kind, format!("{what}: {e}"))
    }

    /// One control cycle with an optional new command (kPa). When armed and `command` is `None`,
    /// the last command is held (and the command deadline runs). Faults are latched and reported,
    /// never returned as errors.
    pub fn cycle(&mut self, command: Option<&Pressures>) -> CycleReport {
        self.cycle += 1;
        let now = Instant::now();
        let mut new_fault: Option<Fault> = None;
        let fault = |f: Fault, slot: &mut Option<Fault>| {
            if slot.is_none() {
                *slot = Some(f);
            }
        };
        let armed = self.sup.is_armed();
        // (1) stop signals and the command deadline.
        if armed {
            if crate::stop::panicked() {
                fault(
                    Fault::new(FaultKind::Panic, "a thread panicked"),
                    &mut new_fault,
                );
            }
            if self.interrupt.is_some_and(|f| f.load(Ordering::SeqCst)) {
                fault(
                    Fault::new(
                        FaultKind::Interrupted,
                        "stop requested (Ctrl-C, SIGTERM or SIGHUP)",
                    ),
                    &mut new_fault,
                );
            }
            if command.is_some() {
                self.last_command_at = now;
            } else {
                let deadline =
                    self.cfg.control.period() * self.cfg.watchdog.command_deadline_periods;
                let age = now.saturating_duration_since(self.last_command_at);
                if age > deadline {
                    fault(
                        Fault::new(
                            FaultKind::CommandDeadline,
                            format!(
                                "no new command for {:.1} ms (deadline {} periods = {:.1} ms)",
                                age.as_secs_f64() * 1e3,
                                self.cfg.watchdog.command_deadline_periods,
                                deadline.as_secs_f64() * 1e3
                            ),
                        ),
                        &mut new_fault,
                    );
                }
            }
        }
        if let Some(c) = command {
            self.last_request = Some(*c);
        }
        // (2) the frame to send.
        let frame: Filtered = match (&new_fault, self.sup.is_armed()) {
            (None, true) => {
                let req = self.last_request.unwrap_or_else(|| {
                    self.sup
                        .last_sent()
                        .map(|c| self.cfg.setpoints.scaling.decode(c))
                });
                match self.sup.filter(&req) {
                    Ok(f) => f,
                    Err(SafetyError::Fault(f)) => {
                        // The supervisor latched it itself: log the rejected command, the fault,
                        // and vent.
                        if let Some(req) = command {
                            let safe = self.sup.safe_frame();
                            let msg = CommandMsg::filtered(*req, safe.applied);
                            self.log_now(|log, t| log.command(t, &msg));
                        }
                        let from = "armed";
                        self.safety(SafetyKind::Fault, Some(from), "faulted", f.to_string());
                        self.verify_vent("after fault");
                        let safe = self.sup.safe_frame();
                        let mut r = self.report(now, command, &safe, true, None);
                        r.new_fault = Some(f);
                        self.flush_raw();
                        self.last_report = Some(r.clone());
                        return r;
                    }
                    Err(SafetyError::NotArmed) => self.sup.safe_frame(),
                }
            }
            _ => self.sup.safe_frame(),
        };
        if let Some(req) = command {
            let msg = CommandMsg::filtered(*req, frame.applied);
            self.log_now(|log, t| log.command(t, &msg));
        }
        // (3) write.
        let mut written = false;
        if new_fault.is_none() {
            match self.write_setpoints(&frame.registers) {
                Ok(()) => written = true,
                Err(e) => fault(Self::link_fault(&e, "set-point write"), &mut new_fault),
            }
        }
        // (4) pressures.
        let mut pressures = None;
        if new_fault.is_none() {
            match self.read_pressures() {
                Ok(p) => {
                    pressures = Some(p);
                    self.log_now(|log, t| log.pressure(t, p));
                    if self.sup.is_armed() {
                        let tol = self.cfg.watchdog.readback_tolerance_kpa;
                        let worst = (0..N_MUSCLES)
                            .map(|i| (i, (p[i] - frame.applied[i]).abs()))
                            .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
                        if worst.1 > tol {
                            self.mismatch_run += 1;
                        } else {
                            self.mismatch_run = 0;
                        }
                        if self.mismatch_run >= self.cfg.watchdog.readback_periods {
                            fault(
                                Fault::new(
                                    FaultKind::PressureMismatch,
                                    format!(
                                        "channel {}: measured {:.1} kPa vs set-point {:.1} kPa (tolerance {tol} kPa) for {} periods",
                                        worst.0, p[worst.0], frame.applied[worst.0], self.mismatch_run
                                    ),
                                ),
                                &mut new_fault,
                            );
                        }
                    }
                }
                Err(e) => fault(Self::link_fault(&e, "pressure read"), &mut new_fault),
            }
        }
        // (5) tracker.
        let poll = self.tracker.poll();
        let health = self.tracker_health();
        let mut position = None;
        match (&poll, &health) {
            (Err(e), _) => {
                if self.sup.is_armed() {
                    fault(
                        Fault::new(FaultKind::TrackerStale, e.to_string()),
                        &mut new_fault,
                    );
                }
            }
            (Ok(()), TrackerHealth::Ok(s)) => {
                position = Some(s.pos);
                if self.last_position != Some(s.pos) {
                    self.last_position = Some(s.pos);
                    let msg = PositionMsg::new(s.pos, PositionSource::Tracker);
                    self.log_now(|log, t| log.position(t, &msg));
                }
                if self.sup.is_armed() {
                    if let Some(why) = self.outside_workspace(&s.pos) {
                        fault(Fault::new(FaultKind::Workspace, why), &mut new_fault);
                    }
                }
            }
            (Ok(()), TrackerHealth::Stale(age)) => {
                if self.sup.is_armed() {
                    let why = match age {
                        Some(a) => format!(
                            "no new tracker frame for {:.0} ms (limit {} ms)",
                            a.as_secs_f64() * 1e3,
                            self.cfg.watchdog.tracker_stale_ms
                        ),
                        None => "no tracker frame received".into(),
                    };
                    fault(Fault::new(FaultKind::TrackerStale, why), &mut new_fault);
                }
            }
            (Ok(()), TrackerHealth::Invalid { count, reason }) => {
                if self.sup.is_armed() {
                    fault(
                        Fault::new(
                            FaultKind::TrackerInvalid,
                            format!("{count} invalid tracker frame(s): {reason}"),
                        ),
                        &mut new_fault,
                    );
                }
            }
        }
        if let Some(e) = self.log_error.take() {
            if self.sup.is_armed() {
                fault(
                    Fault::new(FaultKind::Log, format!("log write failed: {e}")),
                    &mut new_fault,
                );
            }
        }
        let mut report = self.report(now, command, &frame, written, pressures);
        report.position = position;
        if let Some(f) = new_fault.clone() {
            self.enter_safe_state(f);
            let safe = self.sup.safe_frame();
            report.applied = safe.applied;
            report.registers = safe.registers;
            report.state = self.sup.state().clone();
        }
        report.new_fault = new_fault;
        self.flush_raw();
        self.last_report = Some(report.clone());
        report
    }

    /// Log through `f` at the current time; a failure is remembered and faults an armed device
    /// at the end of the cycle.
    fn log_now(&mut self, f: impl FnOnce(&mut Logger, u64) -> Result<(), pcm_log::LogError>) {
        let t = self.t_ns();
        if let Some(log) = self.log.as_mut() {
            if let Err(e) = f(log, t) {
                self.log_error.get_or_insert(e.to_string());
            }
        }
    }

    fn report(
        &self,
        now: Instant,
        command: Option<&Pressures>,
        frame: &Filtered,
        written: bool,
        pressures: Option<Pressures>,
    ) -> CycleReport {
        CycleReport {
            cycle: self.cycle,
            t_s: now.saturating_duration_since(self.start).as_secs_f64(),
            state: self.sup.state().clone(),
            requested: command.copied(),
            applied: frame.applied,
            registers: frame.registers,
            written,
            pressures,
            position: None,
            new_fault: None,
        }
    }

    /// Connect-and-report: read the set-points and sensors back, look at the tracker. Writes
    /// nothing.
    pub fn check(&mut self) -> Result<CheckReport, DeviceError> {
        let regs = self.read_setpoints();
        self.flush_raw();
        let regs = regs?;
        let t0 = Instant::now();
        let p = self.read_pressures();
        let round_trip = t0.elapsed();
        self.flush_raw();
        let p = p?;
        std::thread::sleep(Duration::from_millis(
            self.cfg.watchdog.tracker_stale_ms.min(500),
        ));
        self.tracker.poll()?;
        let health = self.tracker_health();
        let position = match &health {
            TrackerHealth::Ok(s) => Some(s.pos),
            _ => None,
        };
        Ok(CheckReport {
            setpoints_kpa: regs
                .iter()
                .map(|c| self.cfg.setpoints.scaling.decode(*c))
                .collect(),
            setpoint_registers: regs,
            pressures_kpa: p.to_vec(),
            position,
            tracker: format!("{health:?}"),
            round_trip,
        })
    }

    /// Time left until the next control period is due (zero when due or never paced).
    pub fn time_to_next_cycle(&self) -> Duration {
        self.next_due.map_or(Duration::ZERO, |d| {
            d.saturating_duration_since(Instant::now())
        })
    }

    /// Sleep until the next control period is due (a fixed schedule; a late cycle restarts it).
    pub fn pace(&mut self) {
        let period = self.cfg.control.period();
        let now = Instant::now();
        match self.next_due {
            Some(due) if due > now => {
                std::thread::sleep(due - now);
                self.next_due = Some(due + period);
            }
            Some(due) if now < due + period => self.next_due = Some(due + period),
            _ => self.next_due = Some(now + period),
        }
    }

    /// Disarm, vent, verify, and hand back the logger (unfinished) for the caller to finish.
    pub fn close(mut self) -> Option<Logger> {
        self.disarm();
        self.configured = false;
        self.log.take()
    }
}

impl<T: Transport> Drop for Device<T> {
    fn drop(&mut self) {
        if self.sup.is_armed() {
            self.enter_safe_state(Fault::new(
                FaultKind::Dropped,
                if std::thread::panicking() {
                    "device dropped while unwinding from a panic"
                } else {
                    "device dropped while armed"
                },
            ));
        } else if self.configured {
            self.verify_vent("on drop");
        }
    }
}

fn backend(e: StepError) -> DynamicsError {
    DynamicsError::from_backend(e)
}

impl<T: Transport> Dynamics for Device<T> {
    fn dt(&self) -> f64 {
        self.cfg.dt_s()
    }

    fn p_max(&self) -> f64 {
        self.cfg.limits.p_max_kpa
    }

    /// On hardware the seed has no effect; the arm is driven to `pressures` (slew-limited) and
    /// held there for `control.settle_periods` periods.
    fn reset(&mut self, pressures: &Pressures, _seed: u64) -> Result<Position, DynamicsError> {
        pcm_core::check_finite("initial pressures", pressures)?;
        let mut pos = None;
        for _ in 0..self.cfg.control.settle_periods.max(1) {
            pos = Some(self.step(pressures)?);
        }
        pos.ok_or_else(|| backend(StepError::NoPosition))
    }

    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError> {
        if !self.sup.is_armed() {
            return Err(backend(match self.sup.fault() {
                Some(f) => StepError::Vented(f.clone()),
                None => StepError::NotArmed,
            }));
        }
        self.pace();
        let r = self.cycle(Some(command));
        if let Some(f) = r.new_fault {
            return Err(backend(StepError::Faulted(f)));
        }
        r.position.ok_or_else(|| backend(StepError::NoPosition))
    }
}
