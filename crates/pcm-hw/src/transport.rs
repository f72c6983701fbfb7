//! The byte transport under the Modbus client: a serial port (`serialport`, default features
//! off, which opens any tty path on Linux — a USB/RS-485 adapter or a pseudo-terminal).

use crate::config::{Parity, SerialConfig};
use std::io::{self, Read, Write};
use std::time::Duration;

/// A bidirectional byte stream with read timeouts.
pub trait Transport: Send {
    /// Write all of `bytes`.
    fn write_all_bytes(&mut self, bytes: &[u8]) -> io::Result<()>;
    /// Read what arrives within `timeout` into `buf`; `Ok(0)` when nothing did.
    fn read_some(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize>;
    /// Discard bytes received but not yet read.
    fn clear_input(&mut self) -> io::Result<()>;
}

impl Transport for serialport::TTYPort {
    fn write_all_bytes(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.write_all(bytes)?;
        self.flush()
    }

    fn read_some(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        use serialport::SerialPort;
        self.set_timeout(timeout.max(Duration::from_micros(100)))
            .map_err(io::Error::from)?;
        match self.read(buf) {
            Ok(n) => Ok(n),
            Err(e) if e.kind() == io::ErrorKind::TimedOut => Ok(0),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => Ok(0),
            Err(e) => Err(e),
        }
    }

    fn clear_input(&mut self) -> io::Result<()> {
        use serialport::SerialPort;
        self.clear(serialport::ClearBuffer::Input)
            .map_err(io::Error::from)
    }
}

/// Open the serial port of `cfg` (raw mode, no flow control). The error names the path.
pub fn open_serial(cfg: &SerialConfig) -> io::Result<serialport::TTYPort> {
    let parity = match cfg.parity {
        Parity::None => serialport::Parity::None,
        Parity::Even => serialport::Parity::Even,
        Parity::Odd => serialport::Parity::Odd,
    };
    let data_bits = if cfg.data_bits == 7 {
        serialport::DataBits::Seven
    } else {
        serialport::DataBits::Eight
    };
    let stop_bits = if cfg.stop_bits == 2 {
        serialport::StopBits::Two
    } else {
        serialport::StopBits::One
    };
    serialport::new(&cfg.port, cfg.baud)
        .parity(parity)
        .data_bits(data_bits)
        .stop_bits(stop_bits)
        .flow_control(serialport::FlowControl::None)
        .timeout(Duration::from_millis(10))
        .open_native()
        .map_err(|e| io::Error::other(format!("cannot open serial port {}: {e}", cfg.port)))
}
