//! Position tracker input over UDP: one datagram per camera frame with a timestamp, the tip
//! position in mm and a validity flag, as JSON or CSV.
//!
//! - JSON: `{"t": 12.34, "x": 1.5, "y": -80.0, "z": 740.2, "valid": true}` (other keys, e.g.
//!   a marker id, are ignored; a missing `valid` means true; `null` coordinates are invalid);
//! - CSV: `t,x,y,z,valid` with `valid` one of `1`, `0`, `true`, `false` (optional, default true);
//!   coordinates may be `nan`.
//!
//! [`parse_datagram`] never panics on any bytes. [`UdpTracker`] drains the socket without
//! blocking and keeps the newest frame; a frame counts as new only when its timestamp advances,
//! so a frozen tracker that keeps repeating one frame goes stale like a silent one.

use crate::config::TrackerFormat;
use pcm_core::Position;
use serde::Deserialize;
use std::net::UdpSocket;
use std::time::{Duration, Instant};
use thiserror::Error;

/// Errors of the tracker input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum TrackerError {
    /// A datagram that is not a tracker frame.
    #[error("bad tracker datagram: {0}")]
    Parse(String),
    /// A frame that says it is valid but carries a non-finite value.
    #[error("tracker frame marked valid has a non-finite value: t={t}, position {pos:?}")]
    NonFinite {
        /// Timestamp.
        t: f64,
        /// Position.
        pos: [f64; 3],
    },
    /// The UDP socket could not be opened or read.
    #[error("tracker socket {addr}: {message}")]
    Socket {
        /// Address.
        addr: String,
        /// OS message.
        message: String,
    },
}

/// One tracker frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerSample {
    /// Timestamp in s on the tracker's clock.
    pub t_s: f64,
    /// Tip position (mm), base frame.
    pub pos: Position,
    /// The tracker's validity flag (marker seen).
    pub valid: bool,
}

#[derive(Deserialize)]
struct JsonFrame {
    t: f64,
    x: Option<f64>,
    y: Option<f64>,
    z: Option<f64>,
    #[serde(default = "default_true")]
    valid: bool,
}

fn default_true() -> bool {
    true
}

fn parse_json(text: &str) -> Result<TrackerSample, TrackerError> {
    let f: JsonFrame =
        serde_json::from_str(text).map_err(|e| TrackerError::Parse(format!("JSON: {e}")))?;
    let (valid, pos) = match (f.x, f.y, f.z) {
        (Some(x), Some(y), Some(z)) => (f.valid, [x, y, z]),
        _ => (false, [f64::NAN; 3]),
    };
    Ok(TrackerSample {
        t_s: f.t,
        pos,
        valid,
    })
}

fn parse_csv(text: &str) -> Result<TrackerSample, TrackerError> {
    let fields: Vec<&str> = text.trim().split(',').map(str::trim).collect();
    if !(4..=5).contains(&fields.len()) {
        return Err(TrackerError::Parse(format!(
            "CSV: expected t,x,y,z[,valid], got {} fields",
            fields.len()
        )));
    }
    let num = |i: usize, name: &str| {
        fields[i].parse::<f64>().map_err(|_| {
            TrackerError::Parse(format!("CSV: {name} = {:?} is not a number", fields[i]))
        })
    };
    let valid = match fields.get(4).copied() {
        None | Some("1") | Some("true") => true,
        Some("0") | Some("false") => false,
        Some(other) => {
            return Err(TrackerError::Parse(format!(
                "CSV: valid = {other:?}, expected 1, 0, true or false"
            )))
        }
    };
    Ok(TrackerSample {
        t_s: num(0, "t")?,
        pos: [num(1, "x")?, num(2, "y")?, num(3, "z")?],
        valid,
    })
}

/// Parse one datagram. A frame marked valid must have finite values (else
/// [`TrackerError::NonFinite`]); a frame marked invalid is returned as it is.
pub fn parse_datagram(bytes: &[u8], format: TrackerFormat) -> Result<TrackerSample, TrackerError> {
    let text = std::str::from_utf8(bytes)
        .map_err(|_| TrackerError::Parse("not UTF-8".into()))?
        .trim();
    let json = match format {
        TrackerFormat::Json => true,
        TrackerFormat::Csv => false,
        TrackerFormat::Auto => text.starts_with('{'),
    };
    let s = if json {
        parse_json(text)?
    } else {
        parse_csv(text)?
    };
    if !s.t_s.is_finite() {
        return Err(TrackerError::Parse(format!(
            "timestamp {} is not finite",
            s.t_s
        )));
    }
    if s.valid && !s.pos.iter().all(|v| v.is_finite()) {
        return Err(TrackerError::NonFinite {
            t: s.t_s,
            pos: s.pos,
        });
    }
    Ok(s)
}

/// Encode a frame as the JSON datagram [`parse_datagram`] reads (non-finite coordinates become
/// `null`, which reads back as an invalid frame).
pub fn encode_json(s: &TrackerSample) -> String {
    let v = |x: f64| {
        if x.is_finite() {
            format!("{x}")
        } else {
            "null".to_owned()
        }
    };
    format!(
        "{{\"t\":{},\"x\":{},\"y\":{},\"z\":{},\"valid\":{}}}",
        v(s.t_s),
        v(s.pos[0]),
        v(s.pos[1]),
        v(s.pos[2]),
        s.valid
    )
}

/// What the tracker watchdog sees at one instant.
#[derive(Debug, Clone, PartialEq)]
pub enum TrackerHealth {
    /// A valid frame, new within the staleness limit.
    Ok(TrackerSample),
    /// No new frame for `age` (or never one: `None`).
    Stale(Option<Duration>),
    /// `count` invalid frames in a row; the last error.
    Invalid {
        /// Consecutive invalid frames.
        count: u32,
        /// Why the last one was invalid.
        reason: String,
    },
}

/// A non-blocking UDP tracker receiver.
#[derive(Debug)]
pub struct UdpTracker {
    socket: UdpSocket,
    addr: String,
    format: TrackerFormat,
    latest: Option<(TrackerSample, Instant)>,
    invalid_run: u32,
    last_error: Option<String>,
    received: u64,
    rejected: u64,
}

impl UdpTracker {
    /// Bind `addr` (e.g. `127.0.0.1:9870`; port 0 picks a free one).
    pub fn bind(addr: &str, format: TrackerFormat) -> Result<Self, TrackerError> {
        let err = |e: std::io::Error| TrackerError::Socket {
            addr: addr.to_owned(),
            message: e.to_string(),
        };
        let socket = UdpSocket::bind(addr).map_err(err)?;
        socket.set_nonblocking(true).map_err(err)?;
        Ok(Self {
            socket,
            addr: addr.to_owned(),
            format,
            latest: None,
            invalid_run: 0,
            last_error: None,
            received: 0,
            rejected: 0,
        })
    }

    /// The bound local address.
    pub fn local_addr(&self) -> Result<std::net::SocketAddr, TrackerError> {
        self.socket.local_addr().map_err(|e| TrackerError::Socket {
            addr: self.addr.clone(),
            message: e.to_string(),
        })
    }

    /// Datagrams received and rejected so far.
    pub fn counts(&self) -> (u64, u64) {
        (self.received, self.rejected)
    }

    /// Read every datagram waiting on the socket (never blocks).
    pub fn poll(&mut self) -> Result<(), TrackerError> {
        let mut buf = [0u8; 1024];
        loop {
            match self.socket.recv(&mut buf) {
                Ok(n) => {
                    self.received += 1;
                    self.accept(parse_datagram(&buf[..n], self.format));
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(()),
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                // A datagram larger than the buffer is truncated on Linux (no error); other
                // errors (e.g. ICMP port unreachable on a connected socket) are reported.
                Err(e) => {
                    return Err(TrackerError::Socket {
                        addr: self.addr.clone(),
                        message: e.to_string(),
                    })
                }
            }
        }
    }

    fn accept(&mut self, frame: Result<TrackerSample, TrackerError>) {
        match frame {
            Ok(s) if s.valid => {
                let advances = self.latest.is_none_or(|(prev, _)| s.t_s > prev.t_s);
                if advances {
                    self.latest = Some((s, Instant::now()));
                }
                self.invalid_run = 0;
            }
            Ok(s) => {
                self.rejected += 1;
                self.invalid_run += 1;
                self.last_error = Some(format!("frame at t={} s marked invalid", s.t_s));
            }
            Err(e) => {
                self.rejected += 1;
                self.invalid_run += 1;
                self.last_error = Some(e.to_string());
            }
        }
    }

    /// The newest valid frame and when it arrived.
    pub fn latest(&self) -> Option<(TrackerSample, Instant)> {
        self.latest
    }

    /// The watchdog's view: invalid after `max_invalid` invalid frames in a row, stale when the
    /// newest valid frame is older than `stale`.
    pub fn health(&self, now: Instant, stale: Duration, max_invalid: u32) -> TrackerHealth {
        if self.invalid_run >= max_invalid {
            return TrackerHealth::Invalid {
                count: self.invalid_run,
                reason: self.last_error.clone().unwrap_or_default(),
            };
        }
        match self.latest {
            None => TrackerHealth::Stale(None),
            Some((s, at)) => {
                let age = now.saturating_duration_since(at);
                if age > stale {
                    TrackerHealth::Stale(Some(age))
                } else {
                    TrackerHealth::Ok(s)
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_and_csv_frames_parse() {
        let j = parse_datagram(
            br#"{"t": 1.5, "x": 1.0, "y": -80.0, "z": 740.0, "valid": true, "id": 3}"#,
            TrackerFormat::Auto,
        )
        .unwrap();
        assert_eq!(j.pos, [1.0, -80.0, 740.0]);
        assert!(j.valid);
        let c = parse_datagram(b"1.5, 1.0,-80,740 ,0\n", TrackerFormat::Auto).unwrap();
        assert_eq!((c.t_s, c.pos, c.valid), (1.5, [1.0, -80.0, 740.0], false));
        let c = parse_datagram(b"2,0,0,830", TrackerFormat::Csv).unwrap();
        assert!(c.valid);
        let s = TrackerSample {
            t_s: 0.25,
            pos: [1.25, 2.5, 800.0],
            valid: true,
        };
        assert_eq!(
            parse_datagram(encode_json(&s).as_bytes(), TrackerFormat::Json).unwrap(),
            s
        );
    }

    #[test]
    fn nan_or_null_is_never_a_valid_position() {
        assert!(matches!(
            parse_datagram(b"1,nan,0,830,1", TrackerFormat::Csv),
            Err(TrackerError::NonFinite { .. })
        ));
        let s = parse_datagram(br#"{"t":1,"x":null,"y":0,"z":830}"#, TrackerFormat::Json).unwrap();
        assert!(!s.valid);
        let lost = TrackerSample {
            t_s: 1.0,
            pos: [f64::NAN; 3],
            valid: true,
        };
        assert!(
            !parse_datagram(encode_json(&lost).as_bytes(), TrackerFormat::Json)
                .unwrap()
                .valid
        );
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        for bad in [
            &b""[..],
            b"\xff\xfe",
            b"{",
            b"1,2,3",
            b"1,2,3,4,5,6",
            b"a,b,c,d",
            b"1,2,3,4,maybe",
            br#"{"t":"x"}"#,
            b"inf,0,0,0,1",
        ] {
            assert!(parse_datagram(bad, TrackerFormat::Auto).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn random_bytes_never_panic() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let alphabet = b"{}\",:.0123456789-+eEnaifltrusxyzv ";
        for _ in 0..5000 {
            let n = rng.gen_range(0..48);
            let bytes: Vec<u8> = if rng.gen_bool(0.5) {
                (0..n).map(|_| rng.gen()).collect()
            } else {
                (0..n)
                    .map(|_| alphabet[rng.gen_range(0..alphabet.len())])
                    .collect()
            };
            for f in [TrackerFormat::Json, TrackerFormat::Csv, TrackerFormat::Auto] {
                if let Ok(s) = parse_datagram(&bytes, f) {
                    assert!(s.t_s.is_finite());
                    assert!(!s.valid || s.pos.iter().all(|v| v.is_finite()));
                }
            }
        }
    }

    #[test]
    fn staleness_invalid_runs_and_frozen_frames() {
        let mut t = UdpTracker::bind("127.0.0.1:0", TrackerFormat::Auto).unwrap();
        let addr = t.local_addr().unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let now = Instant::now();
        let stale = Duration::from_millis(50);
        assert_eq!(t.health(now, stale, 2), TrackerHealth::Stale(None));
        tx.send_to(b"1.0,0,0,830,1", addr).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        t.poll().unwrap();
        assert!(matches!(
            t.health(Instant::now(), stale, 2),
            TrackerHealth::Ok(_)
        ));
        let first_at = t.latest().unwrap().1;
        // The same frame again (a frozen tracker) does not refresh it.
        tx.send_to(b"1.0,0,0,830,1", addr).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        t.poll().unwrap();
        assert_eq!(t.latest().unwrap().1, first_at);
        assert!(matches!(
            t.health(first_at + Duration::from_millis(60), stale, 2),
            TrackerHealth::Stale(Some(_))
        ));
        // Two invalid frames in a row trip the invalid watchdog; a valid one resets the run.
        tx.send_to(b"2.0,0,0,830,0", addr).unwrap();
        tx.send_to(b"garbage", addr).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        t.poll().unwrap();
        assert!(matches!(
            t.health(Instant::now(), stale, 2),
            TrackerHealth::Invalid { count: 2, .. }
        ));
        tx.send_to(b"3.0,0,0,830,1", addr).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        t.poll().unwrap();
        assert!(matches!(
            t.health(Instant::now(), stale, 2),
            TrackerHealth::Ok(_)
        ));
        assert_eq!(t.counts(), (5, 2));
    }
}
