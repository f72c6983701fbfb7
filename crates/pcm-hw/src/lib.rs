//! Hardware driver for the pneumatic arm (SPEC §10): Modbus RTU valve bus over a serial port, UDP
//! position tracker, safety supervisor, device lifecycle, and a [`pcm_core::Dynamics`]
//! implementation over the device. The emulated device (the twin behind a pseudo-terminal) is the
//! crate `pcm-emu`; this crate depends on `pcm-core` only, so the safety-critical code compiles
//! no numerics (no LSTM, faer, rayon, safetensors or nalgebra).
//!
//! ```no_run
//! use pcm_hw::{config::HwConfig, device::Device};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let cfg = HwConfig::load("config/hw-example.toml".as_ref())?;
//! let log = pcm_log::Logger::create("run.mcap", pcm_log::LoggerOptions::realtime())?;
//! let mut dev = Device::open(&cfg, Some(log))?; // port and tracker open, nothing written
//! dev.configure()?;                             // module watchdog set, vented, read back
//! dev.arm()?;                                   // explicit; needs a healthy tracker
//! for _ in 0..50 {
//!     dev.pace();                               // wait for the next control period
//!     let report = dev.cycle(Some(&[100.0; 6])); // filtered, written, read back, watched
//!     if report.new_fault.is_some() {
//!         break;                                // vented already; stays vented
//!     }
//! }
//! if let Some(mut log) = dev.close() {          // disarm, vent, verify
//!     log.finish()?;
//! }
//! # Ok(()) }
//! ```
//!
//! Modules, from the wire up: [`rtu`] (CRC, frames, streaming decoder), [`transport`] (serial
//! port), [`client`] (transactions), [`config`] (the TOML hardware description), [`supervisor`]
//! (limits, slew, latching faults), [`tracker`] (UDP positions), [`device`] (lifecycle, cycle,
//! watchdogs, `Dynamics`), [`watched`] (a keeper thread for the command deadline), [`stop`]
//! (panic hook).

#![forbid(unsafe_code)]

pub mod client;
pub mod config;
pub mod device;
pub mod rtu;
pub mod stop;
pub mod supervisor;
pub mod tracker;
pub mod transport;
pub mod watched;
