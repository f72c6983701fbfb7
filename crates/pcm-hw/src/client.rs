//! Modbus RTU client: one request at a time, per-request timeout, bounded retries, rejection of
//! stale or mismatched replies, every raw frame kept for the log.
//!
//! Before each request the client waits out the inter-frame silence t₃.₅ since the last byte on
//! the line ([`crate::rtu::inter_frame_silence`]) and discards any stale input, so a late reply to
//! an earlier request cannot be taken for the answer to this one. A reply is accepted only when
//! its slave id, function code and shape (register count, echoed address/value) match the
//! request; anything else is dropped and the client keeps listening until the timeout.

use crate::rtu::decoder::{Direction, FrameDecoder};
use crate::rtu::{self, ExceptionCode, Request, Response, RtuError};
use crate::transport::Transport;
use std::time::{Duration, Instant};
use thiserror::Error;

/// Errors of a Modbus transaction.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModbusError {
    /// The request could not be encoded.
    #[error(transparent)]
    Encode(#[from] RtuError),
    /// The slave answered with an exception.
    #[error("slave {slave} rejected function {function:#04x}: {code}")]
    Exception {
        /// Slave id.
        slave: u8,
        /// Function code.
        function: u8,
        /// Exception code.
        code: ExceptionCode,
    },
    /// No matching reply within the timeout, after all retries.
    #[error("no valid reply from slave {slave} to function {function:#04x} after {attempts} attempt(s) of {timeout_ms} ms ({last})")]
    Timeout {
        /// Slave id.
        slave: u8,
        /// Function code.
        function: u8,
        /// Attempts made.
        attempts: u32,
        /// Per-attempt timeout.
        timeout_ms: u64,
        /// What the last attempt saw (silence, CRC errors, a mismatched reply).
        last: String,
    },
    /// The port failed (e.g. the device was unplugged).
    #[error("serial port error: {0}")]
    Io(String),
}

/// Direction of a raw frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameDir {
    /// Sent by pcm.
    Tx,
    /// Received by pcm.
    Rx,
}

/// A raw frame as it went over the line (for `/hw/raw`).
#[derive(Debug, Clone, PartialEq)]
pub struct RawFrame {
    /// When it was sent or completed.
    pub at: Instant,
    /// Direction.
    pub dir: FrameDir,
    /// The bytes, CRC included (for Rx: a CRC-valid frame, or discarded bytes).
    pub bytes: Vec<u8>,
}

/// Transaction counters.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ClientStats {
    /// Requests sent (retries included).
    pub requests: u64,
    /// Attempts that timed out.
    pub timeouts: u64,
    /// CRC-valid replies that did not match the request.
    pub mismatched: u64,
    /// Exception replies.
    pub exceptions: u64,
    /// Bytes dropped while resynchronising.
    pub discarded_bytes: u64,
}

/// A Modbus RTU client over a [`Transport`].
pub struct ModbusClient<T: Transport> {
    transport: T,
    timeout: Duration,
    retries: u32,
    silence: Duration,
    decoder: FrameDecoder,
    last_activity: Instant,
    raw: Vec<RawFrame>,
    stats: ClientStats,
}

fn matches(req: &Request, resp: &Response) -> bool {
    match (req, resp) {
        (Request::ReadHolding { qty, .. }, Response::ReadHolding(v))
        | (Request::ReadInput { qty, .. }, Response::ReadInput(v)) => v.len() == usize::from(*qty),
        (Request::WriteSingle { addr, value }, Response::WriteSingle { addr: a, value: v }) => {
            addr == a && value == v
        }
        (Request::WriteMultiple { start, values }, Response::WriteMultiple { start: s, qty }) => {
            start == s && values.len() == usize::from(*qty)
        }
        _ => false,
    }
}

impl<T: Transport> ModbusClient<T> {
    /// A client with a per-request `timeout`, `retries` repeats, and the inter-frame `silence`.
    pub fn new(transport: T, timeout: Duration, retries: u32, silence: Duration) -> Self {
        Self {
            transport,
            timeout,
            retries,
            silence,
            decoder: FrameDecoder::new(Direction::Responses),
            last_activity: Instant::now(),
            raw: Vec::new(),
            stats: ClientStats::default(),
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> ClientStats {
        let mut s = self.stats.clone();
        s.discarded_bytes = self.decoder.discarded();
        s
    }

    /// Take the raw frames recorded since the last call.
    pub fn drain_raw(&mut self) -> Vec<RawFrame> {
        std::mem::take(&mut self.raw)
    }

    /// The transport.
    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.transport
    }

    fn drop_pending(&mut self) {
        let pending = self.decoder.pending().to_vec();
        if !pending.is_empty() {
            self.raw.push(RawFrame {
                at: Instant::now(),
                dir: FrameDir::Rx,
                bytes: pending,
            });
        }
        self.decoder.clear();
    }

    /// One transaction: send `req` to `slave`, return the matching reply.
    pub fn transact(&mut self, slave: u8, req: &Request) -> Result<Response, ModbusError> {
        let frame = rtu::encode_request(slave, req)?;
        let function = req.function();
        let mut last = String::from("no reply");
        let io = |e: std::io::Error| ModbusError::Io(e.to_string());
        let mut buf = [0u8; 512];
        for _attempt in 0..=self.retries {
            let discarded_before = self.decoder.discarded();
            let quiet = self.last_activity + self.silence;
            let now = Instant::now();
            if quiet > now {
                std::thread::sleep(quiet - now);
            }
            self.transport.clear_input().map_err(io)?;
            let flushed = self.decoder.pending().len() as u64;
            self.drop_pending();
            self.transport.write_all_bytes(&frame).map_err(io)?;
            self.stats.requests += 1;
            let sent = Instant::now();
            self.last_activity = sent;
            self.raw.push(RawFrame {
                at: sent,
                dir: FrameDir::Tx,
                bytes: frame.clone(),
            });
            let deadline = sent + self.timeout;
            loop {
                let now = Instant::now();
                let got = if now < deadline {
                    let n = self
                        .transport
                        .read_some(&mut buf, deadline - now)
                        .map_err(io)?;
                    if n > 0 {
                        self.last_activity = Instant::now();
                        self.decoder.push(&buf[..n]);
                    }
                    n
                } else {
                    0
                };
                let timed_out = Instant::now() >= deadline;
                loop {
                    let f = if timed_out && got == 0 {
                        self.decoder.resync()
                    } else {
                        self.decoder.next_frame()
                    };
                    let Some(f) = f else { break };
                    self.raw.push(RawFrame {
                        at: Instant::now(),
                        dir: FrameDir::Rx,
                        bytes: f.clone(),
                    });
                    match rtu::decode_response(&f) {
                        Ok((s, Response::Exception { function: fc, code }))
                            if s == slave && fc == function =>
                        {
                            self.stats.exceptions += 1;
                            return Err(ModbusError::Exception {
                                slave,
                                function,
                                code,
                            });
                        }
                        Ok((s, resp)) if s == slave && matches(req, &resp) => return Ok(resp),
                        Ok((s, resp)) => {
                            self.stats.mismatched += 1;
                            last = format!("mismatched reply from slave {s}: {resp:?}");
                        }
                        Err(e) => {
                            self.stats.mismatched += 1;
                            last = e.to_string();
                        }
                    }
                }
                if timed_out {
                    break;
                }
            }
            self.stats.timeouts += 1;
            // Bytes dropped while listening (not the stale input flushed before the request).
            let dropped = self.decoder.discarded() - discarded_before - flushed;
            if dropped > 0 && last == "no reply" {
                last = format!("{dropped} byte(s) without a valid frame");
            }
        }
        self.drop_pending();
        Err(ModbusError::Timeout {
            slave,
            function,
            attempts: self.retries + 1,
            timeout_ms: self.timeout.as_millis() as u64,
            last,
        })
    }

    /// 0x03: read `qty` holding registers from `start`.
    pub fn read_holding(
        &mut self,
        slave: u8,
        start: u16,
        qty: u16,
    ) -> Result<Vec<u16>, ModbusError> {
        match self.transact(slave, &Request::ReadHolding { start, qty })? {
            Response::ReadHolding(v) => Ok(v),
            other => Err(ModbusError::Io(format!("unexpected reply {other:?}"))),
        }
    }

    /// 0x04: read `qty` input registers from `start`.
    pub fn read_input(&mut self, slave: u8, start: u16, qty: u16) -> Result<Vec<u16>, ModbusError> {
        match self.transact(slave, &Request::ReadInput { start, qty })? {
            Response::ReadInput(v) => Ok(v),
            other => Err(ModbusError::Io(format!("unexpected reply {other:?}"))),
        }
    }

    /// 0x06: write one holding register.
    pub fn write_single(&mut self, slave: u8, addr: u16, value: u16) -> Result<(), ModbusError> {
        self.transact(slave, &Request::WriteSingle { addr, value })
            .map(|_| ())
    }

    /// 0x10: write consecutive holding registers.
    pub fn write_multiple(
        &mut self,
        slave: u8,
        start: u16,
        values: &[u16],
    ) -> Result<(), ModbusError> {
        self.transact(
            slave,
            &Request::WriteMultiple {
                start,
                values: values.to_vec(),
            },
        )
        .map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// A scripted transport: each request pops the next scripted reply (bytes, possibly
    /// garbage or nothing).
    struct Script {
        replies: VecDeque<Vec<u8>>,
        pending: Vec<u8>,
        sent: Vec<Vec<u8>>,
    }

    impl Transport for Script {
        fn write_all_bytes(&mut self, bytes: &[u8]) -> std::io::Result<()> {
            self.sent.push(bytes.to_vec());
            if let Some(r) = self.replies.pop_front() {
                self.pending.extend(r);
            }
            Ok(())
        }
        fn read_some(&mut self, buf: &mut [u8], timeout: Duration) -> std::io::Result<usize> {
            if self.pending.is_empty() {
                std::thread::sleep(timeout.min(Duration::from_millis(1)));
                return Ok(0);
            }
            // Deliver in 3-byte pieces, as a slow line would.
            let n = self.pending.len().min(3).min(buf.len());
            buf[..n].copy_from_slice(&self.pending[..n]);
            self.pending.drain(..n);
            Ok(n)
        }
        fn clear_input(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn client(replies: Vec<Vec<u8>>, retries: u32) -> ModbusClient<Script> {
        ModbusClient::new(
            Script {
                replies: replies.into(),
                pending: Vec::new(),
                sent: Vec::new(),
            },
            Duration::from_millis(5),
            retries,
            Duration::ZERO,
        )
    }

    fn reply(slave: u8, r: &Response) -> Vec<u8> {
        rtu::encode_response(slave, r).unwrap()
    }

    #[test]
    fn reads_through_garbage_and_split_delivery() {
        let mut r = vec![0xFF, 0x00, 0x42];
        r.extend(reply(1, &Response::ReadInput(vec![1, 2, 3, 4, 5, 6])));
        let mut c = client(vec![r], 0);
        assert_eq!(c.read_input(1, 0, 6).unwrap(), vec![1, 2, 3, 4, 5, 6]);
        assert_eq!(c.stats().discarded_bytes, 3);
        let raw = c.drain_raw();
        assert_eq!(raw[0].dir, FrameDir::Tx);
        assert_eq!(raw.last().unwrap().dir, FrameDir::Rx);
    }

    #[test]
    fn exception_replies_are_typed_and_not_retried() {
        let exc = reply(
            1,
            &Response::Exception {
                function: 0x10,
                code: ExceptionCode::ServerDeviceFailure,
            },
        );
        let mut c = client(vec![exc], 3);
        let err = c.write_multiple(1, 0, &[0; 6]).unwrap_err();
        assert_eq!(
            err,
            ModbusError::Exception {
                slave: 1,
                function: 0x10,
                code: ExceptionCode::ServerDeviceFailure
            }
        );
        assert_eq!(c.stats().requests, 1);
    }

    #[test]
    fn mismatched_and_corrupted_replies_are_rejected_then_retried() {
        let wrong_slave = reply(2, &Response::ReadHolding(vec![9; 6]));
        let mut corrupt = reply(1, &Response::ReadHolding(vec![7; 6]));
        corrupt[4] ^= 0xFF;
        let wrong_count = reply(1, &Response::ReadHolding(vec![7; 5]));
        let good = reply(1, &Response::ReadHolding(vec![7; 6]));
        let mut c = client(vec![wrong_slave, corrupt, wrong_count, good], 3);
        assert_eq!(c.read_holding(1, 0, 6).unwrap(), vec![7; 6]);
        let s = c.stats();
        assert_eq!(s.requests, 4);
        assert_eq!(s.timeouts, 3);
        assert!(s.mismatched >= 2);
    }

    #[test]
    fn silence_is_a_timeout_after_the_bounded_retries() {
        let mut c = client(vec![], 2);
        let err = c.read_input(1, 0, 6).unwrap_err();
        assert!(
            matches!(err, ModbusError::Timeout { attempts: 3, .. }),
            "{err}"
        );
        assert_eq!(c.transport_mut().sent.len(), 3);
    }

    #[test]
    fn write_echo_must_match() {
        let bad_echo = reply(1, &Response::WriteSingle { addr: 5, value: 1 });
        let good_echo = reply(1, &Response::WriteSingle { addr: 5, value: 2 });
        let mut c = client(vec![bad_echo, good_echo], 1);
        c.write_single(1, 5, 2).unwrap();
        assert_eq!(c.stats().mismatched, 1);
    }
}
