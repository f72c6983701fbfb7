//! Hardware driver for the pneumatic arm (SPEC §10): Modbus RTU valve bus over a serial port, UDP
//! position tracker, safety supervisor, device lifecycle, a [`pcm_dynamics::Dynamics`]
//! implementation over the device, and an emulated device (the twin behind a pseudo-terminal).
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
//! (panic hook), [`emulator`] (the twin on a pseudo-terminal, with fault injection).

pub mod client;
pub mod config;
pub mod device;
pub mod emulator;
pub mod rtu;
pub mod stop;
pub mod supervisor;
pub mod tracker;
pub mod transport;
pub mod watched;
