//! The emulated device: the Modbus register map of [`HwConfig`] served on a pseudo-terminal,
//! backed by a plant (the physics twin), with the tip streamed as tracker datagrams over UDP and
//! fault injection — so the whole driver runs over a real serial stack without hardware.
//!
//! Register map (as the config describes it): the six set-point holding registers, the module
//! watchdog's timeout register and its six fault-state registers (holding), and the six pressure
//! sensors (input or holding registers). Any other address gets exception 0x02.
//!
//! Each control period the emulator decodes the set-point registers into kPa, steps the plant,
//! writes the plant's pressures into the sensor registers and sends one tracker datagram. Like a
//! real module with a communication watchdog, it copies its fault-state registers into the
//! set-points when it has heard no valid request for the configured timeout.
//!
//! Every set-point frame received over the wire is recorded ([`Emulator::received`]), so tests can
//! check from the device side that nothing outside the limits or the slew bound was written.

#![forbid(unsafe_code)]

use pcm_core::{DynamicsError, Position, Pressures, N_MUSCLES};
use pcm_hw::config::{HwConfig, RegisterKind};
use pcm_hw::rtu::decoder::{Direction, FrameDecoder};
use pcm_hw::rtu::{self, ExceptionCode, Request, Response};
use pcm_hw::tracker::{encode_json, TrackerSample};
use pcm_hw::transport::Transport;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use thiserror::Error;

/// Errors of starting the emulator.
#[derive(Debug, Error)]
pub enum EmulatorError {
    /// The pseudo-terminal could not be opened.
    #[error("cannot open a pseudo-terminal: {0}")]
    Pty(String),
    /// The tracker socket could not be opened.
    #[error("cannot open the tracker socket: {0}")]
    Socket(String),
    /// The plant failed to reset.
    #[error("plant: {0}")]
    Plant(#[from] DynamicsError),
}

/// What the emulated device runs: a plant with measurable pressures.
pub trait Plant: Send + 'static {
    /// Reset to rest at `pressures`.
    fn reset(&mut self, pressures: &Pressures, seed: u64) -> Result<Position, DynamicsError>;
    /// One control period under `command` (kPa); returns the measured tip (mm).
    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError>;
    /// The actual muscle pressures (kPa), as the sensors see them.
    fn pressures(&self) -> Pressures;
}

impl Plant for pcm_twin::Twin {
    fn reset(&mut self, pressures: &Pressures, seed: u64) -> Result<Position, DynamicsError> {
        pcm_core::Dynamics::reset(self, pressures, seed)
    }
    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError> {
        pcm_core::Dynamics::step(self, command)
    }
    fn pressures(&self) -> Pressures {
        pcm_twin::Twin::pressures(self)
    }
}

/// The twin for an emulated device of `cfg`: its control period and p_max, the default physics
/// (with the integration substep shortened to the period, and the valves' transport delay to half
/// the period, where the period is that short: the twin needs delay < dt and substep ≤ dt).
pub fn twin_for(cfg: &HwConfig) -> Result<pcm_twin::Twin, pcm_twin::TwinConfigError> {
    let d = pcm_twin::TwinConfig::default();
    let dt = cfg.dt_s();
    pcm_twin::Twin::new(pcm_twin::TwinConfig {
        dt_s: dt,
        substep_s: d.substep_s.min(dt),
        delay_s: if d.delay_s < dt { d.delay_s } else { 0.5 * dt },
        p_max_kpa: cfg.limits.p_max_kpa,
        ..d
    })
}

/// A plant that cannot be served with a hardware config ([`twin_for_plant`]).
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// The plant sets a timing or pressure limit that the hardware config contradicts.
    #[error(
        "the plant's {field} = {plant} conflicts with the hardware config's {hw} ({source_key}): \
         leave {field} out of the plant file or make the two agree"
    )]
    Conflict {
        /// The plant field.
        field: &'static str,
        /// Its value in the plant.
        plant: f64,
        /// The hardware config's value.
        hw: f64,
        /// Where the hardware config sets it.
        source_key: &'static str,
    },
    /// The combined configuration is out of range.
    #[error(transparent)]
    Twin(#[from] pcm_twin::TwinConfigError),
}

/// The twin for an emulated device of `cfg` that serves the plant `plant` (a lab arm, e.g. from
/// `TwinConfig::load`): the plant's physics with the hardware config's control period and
/// p_max. The rule: a plant field still at the default twin's value counts as unset, so
/// - `dt_s` and `p_max_kpa` come from the hardware config (`control.period_ms`,
///   `limits.p_max_kpa`); a plant that sets them to another value than the hardware config's
///   is a [`PlantError::Conflict`];
/// - `substep_s` is the plant's, shortened to the period where that is shorter;
/// - `delay_s` is the plant's; the default delay is halved to 0.5·dt where the period is that
///   short (as [`twin_for`]), a plant's own delay of at least dt is a conflict.
///
/// `twin_for_plant(cfg, &TwinConfig::default())` is [`twin_for`]`(cfg)`.
pub fn twin_for_plant(
    cfg: &HwConfig,
    plant: &pcm_twin::TwinConfig,
) -> Result<pcm_twin::Twin, PlantError> {
    let d = pcm_twin::TwinConfig::default();
    let dt = cfg.dt_s();
    let p_max = cfg.limits.p_max_kpa;
    let agree = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0);
    if !agree(plant.dt_s, d.dt_s) && !agree(plant.dt_s, dt) {
        return Err(PlantError::Conflict {
            field: "dt_s",
            plant: plant.dt_s,
            hw: dt,
            source_key: "control.period_ms / 1000",
        });
    }
    if !agree(plant.p_max_kpa, d.p_max_kpa) && !agree(plant.p_max_kpa, p_max) {
        return Err(PlantError::Conflict {
            field: "p_max_kpa",
            plant: plant.p_max_kpa,
            hw: p_max,
            source_key: "limits.p_max_kpa",
        });
    }
    let delay_s = if plant.delay_s < dt {
        plant.delay_s
    } else if agree(plant.delay_s, d.delay_s) {
        0.5 * dt
    } else {
        return Err(PlantError::Conflict {
            field: "delay_s",
            plant: plant.delay_s,
            hw: dt,
            source_key: "control.period_ms / 1000, which the delay must stay below",
        });
    };
    Ok(pcm_twin::Twin::new(pcm_twin::TwinConfig {
        dt_s: dt,
        substep_s: plant.substep_s.min(dt),
        delay_s,
        p_max_kpa: p_max,
        ..plant.clone()
    })?)
}

/// Injected faults; change them at any time with [`Emulator::set_faults`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Answer no request (a silent link).
    pub drop_replies: bool,
    /// Delay every reply by this much.
    pub delay: Duration,
    /// Flip a bit in every reply (its CRC then fails).
    pub corrupt: bool,
    /// Send every reply in two pieces with a pause between them.
    pub split: bool,
    /// Answer every request with this exception.
    pub exception: Option<ExceptionCode>,
    /// Keep repeating the last tracker datagram (same timestamp).
    pub frozen_tracker: bool,
    /// Send no tracker datagrams.
    pub silent_tracker: bool,
    /// Send tracker frames marked invalid.
    pub invalid_tracker: bool,
    /// Send tracker frames marked valid but with NaN coordinates (as CSV `nan`).
    pub nan_tracker: bool,
    /// Add a drift to the reported x, in mm per s since the fault was set (out of the workspace).
    pub drift_mm_per_s: f64,
    /// Add this offset to every pressure-sensor reading (a read-back mismatch).
    pub pressure_offset_kpa: f64,
    /// Close the pseudo-terminal (the port disappears).
    pub disconnect: bool,
}

/// A set-point frame as the emulator received it over the wire.
#[derive(Debug, Clone, PartialEq)]
pub struct SetpointFrame {
    /// Time since the emulator started, in s.
    pub t_s: f64,
    /// The six set-point registers after the write.
    pub registers: [u16; N_MUSCLES],
}

struct Shared {
    faults: Mutex<(Faults, Instant)>,
    holding: Mutex<Vec<u16>>,
    received: Mutex<Vec<SetpointFrame>>,
    watchdog_trips: Mutex<u64>,
    stop: AtomicBool,
    closed: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A poisoned lock only means another thread panicked while holding it; the data (registers,
    // records) is still the best information there is.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A running emulated device. Dropping it stops it and closes the pseudo-terminal.
pub struct Emulator {
    shared: Arc<Shared>,
    path: String,
    tracker_target: SocketAddr,
    thread: Option<JoinHandle<()>>,
}

impl Emulator {
    /// Start serving `cfg`'s register map on a new pseudo-terminal, backed by `plant` (reset to
    /// rest with `seed`), streaming the tip to `tracker_target` (default: `cfg.tracker.bind`).
    pub fn start<P: Plant>(
        cfg: &HwConfig,
        mut plant: P,
        seed: u64,
        tracker_target: Option<SocketAddr>,
    ) -> Result<Self, EmulatorError> {
        let (master, slave) =
            serialport::TTYPort::pair().map_err(|e| EmulatorError::Pty(e.to_string()))?;
        let path = serialport::SerialPort::name(&slave)
            .ok_or_else(|| EmulatorError::Pty("the pseudo-terminal has no path".into()))?;
        let target = match tracker_target {
            Some(t) => t,
            None => cfg
                .tracker
                .bind
                .parse()
                .map_err(|e| EmulatorError::Socket(format!("{}: {e}", cfg.tracker.bind)))?,
        };
        let udp =
            UdpSocket::bind("127.0.0.1:0").map_err(|e| EmulatorError::Socket(e.to_string()))?;
        let safe = cfg.limits.safe_kpa.map(|p| cfg.setpoints.scaling.encode(p));
        let mut holding = vec![0u16; 0x1_0000];
        let sp = usize::from(cfg.setpoints.start_register);
        holding[sp..sp + N_MUSCLES].copy_from_slice(&safe);
        plant.reset(&cfg.limits.safe_kpa, seed)?;
        let shared = Arc::new(Shared {
            faults: Mutex::new((Faults::default(), Instant::now())),
            holding: Mutex::new(holding),
            received: Mutex::new(Vec::new()),
            watchdog_trips: Mutex::new(0),
            stop: AtomicBool::new(false),
            closed: AtomicBool::new(false),
        });
        let server = Server {
            cfg: cfg.clone(),
            shared: Arc::clone(&shared),
            master: Some(master),
            slave: Some(slave),
            udp,
            target,
            start: Instant::now(),
            input: vec![0u16; N_MUSCLES],
            last_valid_rx: None,
            last_datagram: None,
        };
        let thread = std::thread::Builder::new()
            .name("pcm-emulator".into())
            .spawn(move || server.run(plant))
            .map_err(|e| EmulatorError::Pty(format!("cannot start the emulator thread: {e}")))?;
        Ok(Self {
            shared,
            path,
            tracker_target: target,
            thread: Some(thread),
        })
    }

    /// The pseudo-terminal path a client opens (e.g. `/dev/pts/7`).
    pub fn port_path(&self) -> &str {
        &self.path
    }

    /// Where tracker datagrams go.
    pub fn tracker_target(&self) -> SocketAddr {
        self.tracker_target
    }

    /// Replace the injected faults (the drift clock restarts).
    pub fn set_faults(&self, faults: Faults) {
        *lock(&self.shared.faults) = (faults, Instant::now());
    }

    /// Every set-point frame received so far.
    pub fn received(&self) -> Vec<SetpointFrame> {
        lock(&self.shared.received).clone()
    }

    /// The set-point registers now in force (the valves' state), raw counts.
    pub fn setpoint_registers(&self, cfg: &HwConfig) -> [u16; N_MUSCLES] {
        let h = lock(&self.shared.holding);
        let sp = usize::from(cfg.setpoints.start_register);
        let mut out = [0u16; N_MUSCLES];
        out.copy_from_slice(&h[sp..sp + N_MUSCLES]);
        out
    }

    /// How often the module's communication watchdog has fired.
    pub fn watchdog_trips(&self) -> u64 {
        *lock(&self.shared.watchdog_trips)
    }

    /// True once the pseudo-terminal was closed (disconnect fault or stop); the emulated module
    /// keeps running (plant, watchdog) after a disconnect.
    pub fn is_closed(&self) -> bool {
        self.shared.closed.load(Ordering::SeqCst)
    }

    /// Stop serving and close the pseudo-terminal.
    pub fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.stop();
    }
}

struct Server {
    cfg: HwConfig,
    shared: Arc<Shared>,
    master: Option<serialport::TTYPort>,
    /// Held open so the master never sees a hang-up between two clients.
    slave: Option<serialport::TTYPort>,
    udp: UdpSocket,
    target: SocketAddr,
    start: Instant,
    input: Vec<u16>,
    last_valid_rx: Option<Instant>,
    last_datagram: Option<Vec<u8>>,
}

fn in_block(addr: usize, qty: usize, start: u16) -> bool {
    let s = usize::from(start);
    addr >= s && addr + qty <= s + N_MUSCLES
}

impl Server {
    fn run<P: Plant>(mut self, mut plant: P) {
        let period = self.cfg.control.period();
        let mut decoder = FrameDecoder::new(Direction::Requests);
        let mut next_tick = Instant::now() + period;
        let mut buf = [0u8; 512];
        while !self.shared.stop.load(Ordering::SeqCst) {
            let faults = lock(&self.shared.faults).clone();
            if faults.0.disconnect && self.master.is_some() {
                // The port disappears; the module itself (plant, watchdog) keeps running.
                self.master = None;
                self.slave = None;
                self.shared.closed.store(true, Ordering::SeqCst);
            }
            let now = Instant::now();
            let wait = next_tick
                .saturating_duration_since(now)
                .min(Duration::from_millis(2));
            let n = match self.master.as_mut() {
                Some(m) => m.read_some(&mut buf, wait).unwrap_or(0),
                None => {
                    std::thread::sleep(wait);
                    0
                }
            };
            if n > 0 {
                decoder.push(&buf[..n]);
                while let Some(frame) = decoder.next_frame() {
                    self.handle(&frame, &faults.0);
                }
            }
            let now = Instant::now();
            if now >= next_tick {
                self.tick(&mut plant, &faults);
                next_tick += period;
                if next_tick < now {
                    next_tick = now + period;
                }
            }
        }
        self.master = None;
        self.slave = None;
        self.shared.closed.store(true, Ordering::SeqCst);
    }

    fn is_ours(&self, slave: u8) -> bool {
        slave == self.cfg.setpoints.slave || slave == self.cfg.sensors.slave
    }

    fn handle(&mut self, frame: &[u8], faults: &Faults) {
        let Ok((slave, req)) = rtu::decode_request(frame) else {
            return;
        };
        if !self.is_ours(slave) || faults.drop_replies {
            return;
        }
        // Only a request the module actually serves feeds its communication watchdog.
        let resp = match faults.exception {
            Some(code) => Response::Exception {
                function: req.function(),
                code,
            },
            None => {
                self.last_valid_rx = Some(Instant::now());
                self.serve(slave, &req)
            }
        };
        let Ok(mut bytes) = rtu::encode_response(slave, &resp) else {
            return;
        };
        if !faults.delay.is_zero() {
            std::thread::sleep(faults.delay);
        }
        if faults.corrupt {
            let mid = bytes.len() / 2;
            bytes[mid] ^= 0x04;
        }
        let Some(m) = self.master.as_mut() else {
            return;
        };
        if faults.split && bytes.len() > 2 {
            let (a, b) = bytes.split_at(bytes.len() / 2);
            let _ = m.write_all_bytes(a);
            std::thread::sleep(Duration::from_millis(3));
            let _ = m.write_all_bytes(b);
        } else {
            let _ = m.write_all_bytes(&bytes);
        }
    }

    fn serve(&mut self, slave: u8, req: &Request) -> Response {
        let cfg = &self.cfg;
        let exc = |code| Response::Exception {
            function: req.function(),
            code,
        };
        let sp = cfg.setpoints.start_register;
        let wd = &cfg.module_watchdog;
        let holding_ok = |addr: usize, qty: usize| {
            slave == cfg.setpoints.slave
                && (in_block(addr, qty, sp)
                    || (wd.enabled
                        && (in_block(addr, qty, wd.safe_value_register)
                            || (qty == 1 && addr == usize::from(wd.timeout_register)))))
        };
        let sensors_ok = |addr: usize, qty: usize, kind: RegisterKind| {
            slave == cfg.sensors.slave
                && cfg.sensors.kind == kind
                && in_block(addr, qty, cfg.sensors.start_register)
        };
        match req {
            Request::ReadHolding { start, qty } | Request::ReadInput { start, qty } => {
                let (a, q) = (usize::from(*start), usize::from(*qty));
                let holding = matches!(req, Request::ReadHolding { .. });
                let kind = if holding {
                    RegisterKind::Holding
                } else {
                    RegisterKind::Input
                };
                if q == 0 || q > usize::from(rtu::MAX_READ_QTY) {
                    return exc(ExceptionCode::IllegalDataValue);
                }
                if sensors_ok(a, q, kind) {
                    let off = a - usize::from(cfg.sensors.start_register);
                    let v = self.input[off..off + q].to_vec();
                    return if holding {
                        Response::ReadHolding(v)
                    } else {
                        Response::ReadInput(v)
                    };
                }
                if holding && holding_ok(a, q) {
                    return Response::ReadHolding(lock(&self.shared.holding)[a..a + q].to_vec());
                }
                exc(ExceptionCode::IllegalDataAddress)
            }
            Request::WriteSingle { addr, value } => {
                if !holding_ok(usize::from(*addr), 1) {
                    return exc(ExceptionCode::IllegalDataAddress);
                }
                self.write(usize::from(*addr), &[*value]);
                Response::WriteSingle {
                    addr: *addr,
                    value: *value,
                }
            }
            Request::WriteMultiple { start, values } => {
                if !holding_ok(usize::from(*start), values.len()) {
                    return exc(ExceptionCode::IllegalDataAddress);
                }
                self.write(usize::from(*start), values);
                Response::WriteMultiple {
                    start: *start,
                    qty: values.len() as u16,
                }
            }
        }
    }

    fn write(&mut self, addr: usize, values: &[u16]) {
        let sp = usize::from(self.cfg.setpoints.start_register);
        let mut h = lock(&self.shared.holding);
        h[addr..addr + values.len()].copy_from_slice(values);
        if addr < sp + N_MUSCLES && addr + values.len() > sp {
            let mut registers = [0u16; N_MUSCLES];
            registers.copy_from_slice(&h[sp..sp + N_MUSCLES]);
            drop(h);
            lock(&self.shared.received).push(SetpointFrame {
                t_s: self.start.elapsed().as_secs_f64(),
                registers,
            });
        }
    }

    fn module_watchdog(&mut self) {
        let wd = &self.cfg.module_watchdog;
        if !wd.enabled {
            return;
        }
        let mut h = lock(&self.shared.holding);
        let timeout_ms = h[usize::from(wd.timeout_register)];
        let Some(last) = self.last_valid_rx else {
            return;
        };
        if timeout_ms == 0 || last.elapsed() < Duration::from_millis(u64::from(timeout_ms)) {
            return;
        }
        let (sp, sv) = (
            usize::from(self.cfg.setpoints.start_register),
            usize::from(wd.safe_value_register),
        );
        let safe: Vec<u16> = h[sv..sv + N_MUSCLES].to_vec();
        if h[sp..sp + N_MUSCLES] != safe[..] {
            h[sp..sp + N_MUSCLES].copy_from_slice(&safe);
            *lock(&self.shared.watchdog_trips) += 1;
        }
    }

    fn tick<P: Plant>(&mut self, plant: &mut P, faults: &(Faults, Instant)) {
        self.module_watchdog();
        let (f, since) = faults;
        let sp = usize::from(self.cfg.setpoints.start_register);
        let regs: Vec<u16> = lock(&self.shared.holding)[sp..sp + N_MUSCLES].to_vec();
        let cmd: Pressures = std::array::from_fn(|i| self.cfg.setpoints.scaling.decode(regs[i]));
        let pos = plant.step(&cmd).unwrap_or([f64::NAN; 3]);
        let p = plant.pressures();
        let sc = &self.cfg.sensors.scaling;
        for (reg, kpa) in self.input.iter_mut().zip(p) {
            *reg = sc.encode((kpa + f.pressure_offset_kpa).max(0.0));
        }
        if f.silent_tracker {
            return;
        }
        if f.frozen_tracker {
            if let Some(d) = &self.last_datagram {
                let _ = self.udp.send_to(d, self.target);
            }
            return;
        }
        let t_s = self.start.elapsed().as_secs_f64();
        let drift = f.drift_mm_per_s * since.elapsed().as_secs_f64();
        let bytes = if f.nan_tracker {
            format!("{t_s},nan,nan,nan,1").into_bytes()
        } else {
            encode_json(&TrackerSample {
                t_s,
                pos: [pos[0] + drift, pos[1], pos[2]],
                valid: !f.invalid_tracker,
            })
            .into_bytes()
        };
        let _ = self.udp.send_to(&bytes, self.target);
        self.last_datagram = Some(bytes);
    }
}
