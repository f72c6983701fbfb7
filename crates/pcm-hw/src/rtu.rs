//! Modbus RTU framing: application data units (ADUs) for the four functions pcm uses, exception
//! replies, and a streaming frame decoder.
//!
//! An RTU ADU is `slave id | function code | data | CRC-16 (low byte first)`; see [`crc`].
//! Functions: 0x03 read holding registers, 0x04 read input registers, 0x06 write single
//! register, 0x10 write multiple registers. An exception reply carries `function | 0x80` and an
//! exception code ([`ExceptionCode`]).
//!
//! On a real line frames are delimited by 3.5 character times of silence; over a pseudo-terminal
//! or a USB adapter that timing is not preserved, so [`decoder::FrameDecoder`] frames by the
//! length each function implies and by the CRC, and resynchronises byte by byte on garbage.

pub mod crc;
pub mod decoder;

use thiserror::Error;

/// Function code 0x03: read holding registers.
pub const FC_READ_HOLDING: u8 = 0x03;
/// Function code 0x04: read input registers.
pub const FC_READ_INPUT: u8 = 0x04;
/// Function code 0x06: write single register.
pub const FC_WRITE_SINGLE: u8 = 0x06;
/// Function code 0x10: write multiple registers.
pub const FC_WRITE_MULTIPLE: u8 = 0x10;
/// Most registers one read may ask for (Modbus: 125).
pub const MAX_READ_QTY: u16 = 125;
/// Most registers one write-multiple may carry (Modbus: 123).
pub const MAX_WRITE_QTY: u16 = 123;
/// Longest RTU ADU in bytes.
pub const MAX_ADU_LEN: usize = 256;

/// Errors of encoding or decoding a Modbus RTU frame.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum RtuError {
    /// A register count outside what the function allows.
    #[error("register quantity {qty} out of range 1..={max} for function {function:#04x}")]
    Quantity {
        /// Function code.
        function: u8,
        /// The quantity asked for.
        qty: usize,
        /// The function's maximum.
        max: u16,
    },
    /// A register range that runs past address 0xFFFF.
    #[error("register range {start:#06x} + {qty} runs past 0xFFFF")]
    AddressOverflow {
        /// First register.
        start: u16,
        /// Number of registers.
        qty: usize,
    },
    /// Slave id 0 (broadcast) or above 247 where a unicast id is needed.
    #[error("slave id {0} out of range 1..=247")]
    SlaveId(u8),
    /// The CRC of a frame does not match its contents.
    #[error("CRC mismatch in frame {0:02X?}")]
    Crc(Vec<u8>),
    /// A frame whose length does not fit its function code.
    #[error("malformed frame {0:02X?}: {1}")]
    Malformed(Vec<u8>, &'static str),
    /// A function code this driver does not speak.
    #[error("unsupported function code {0:#04x}")]
    UnsupportedFunction(u8),
}

/// A Modbus exception code, as carried by an exception reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ExceptionCode {
    /// 0x01: the function code is not supported by the server.
    IllegalFunction,
    /// 0x02: the register address (or range) is not valid on the server.
    IllegalDataAddress,
    /// 0x03: a value in the request is not allowed (e.g. a quantity out of range).
    IllegalDataValue,
    /// 0x04: an unrecoverable error in the server while performing the action.
    ServerDeviceFailure,
    /// Any other code (0x05 acknowledge, 0x06 busy, 0x0A/0x0B gateway, ...), kept as sent.
    Other(u8),
}

impl ExceptionCode {
    /// The code from its byte.
    pub fn from_byte(b: u8) -> Self {
        match b {
            1 => Self::IllegalFunction,
            2 => Self::IllegalDataAddress,
            3 => Self::IllegalDataValue,
            4 => Self::ServerDeviceFailure,
            other => Self::Other(other),
        }
    }

    /// The byte on the wire.
    pub fn to_byte(self) -> u8 {
        match self {
            Self::IllegalFunction => 1,
            Self::IllegalDataAddress => 2,
            Self::IllegalDataValue => 3,
            Self::ServerDeviceFailure => 4,
            Self::Other(b) => b,
        }
    }
}

impl std::fmt::Display for ExceptionCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::IllegalFunction => write!(f, "illegal function (0x01)"),
            Self::IllegalDataAddress => write!(f, "illegal data address (0x02)"),
            Self::IllegalDataValue => write!(f, "illegal data value (0x03)"),
            Self::ServerDeviceFailure => write!(f, "server device failure (0x04)"),
            Self::Other(b) => write!(f, "exception code {b:#04x}"),
        }
    }
}

/// A request PDU (the part after the slave id, without CRC).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    /// 0x03: read `qty` holding registers from `start`.
    ReadHolding {
        /// First register address.
        start: u16,
        /// Number of registers, 1..=125.
        qty: u16,
    },
    /// 0x04: read `qty` input registers from `start`.
    ReadInput {
        /// First register address.
        start: u16,
        /// Number of registers, 1..=125.
        qty: u16,
    },
    /// 0x06: write `value` into holding register `addr`.
    WriteSingle {
        /// Register address.
        addr: u16,
        /// Value.
        value: u16,
    },
    /// 0x10: write `values` into consecutive holding registers from `start`.
    WriteMultiple {
        /// First register address.
        start: u16,
        /// Values, 1..=123 of them.
        values: Vec<u16>,
    },
}

impl Request {
    /// The function code of this request.
    pub fn function(&self) -> u8 {
        match self {
            Self::ReadHolding { .. } => FC_READ_HOLDING,
            Self::ReadInput { .. } => FC_READ_INPUT,
            Self::WriteSingle { .. } => FC_WRITE_SINGLE,
            Self::WriteMultiple { .. } => FC_WRITE_MULTIPLE,
        }
    }
}

/// A response PDU.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Response {
    /// 0x03 reply: the register values.
    ReadHolding(Vec<u16>),
    /// 0x04 reply: the register values.
    ReadInput(Vec<u16>),
    /// 0x06 reply: the echo of the request.
    WriteSingle {
        /// Register address.
        addr: u16,
        /// Value written.
        value: u16,
    },
    /// 0x10 reply: first register and number of registers written.
    WriteMultiple {
        /// First register address.
        start: u16,
        /// Number of registers written.
        qty: u16,
    },
    /// Exception reply to `function`.
    Exception {
        /// The function code of the failed request (without the 0x80 bit).
        function: u8,
        /// Why it failed.
        code: ExceptionCode,
    },
}

fn check_slave(slave: u8) -> Result<(), RtuError> {
    if (1..=247).contains(&slave) {
        Ok(())
    } else {
        Err(RtuError::SlaveId(slave))
    }
}

fn check_range(function: u8, start: u16, qty: usize, max: u16) -> Result<(), RtuError> {
    if qty == 0 || qty > usize::from(max) {
        return Err(RtuError::Quantity { function, qty, max });
    }
    if usize::from(start) + qty > 0x1_0000 {
        return Err(RtuError::AddressOverflow { start, qty });
    }
    Ok(())
}

fn be(bytes: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([bytes[at], bytes[at + 1]])
}

fn push_be(out: &mut Vec<u8>, v: u16) {
    out.extend_from_slice(&v.to_be_bytes());
}

/// Encode a request ADU: `slave | fc | data | CRC`.
///
/// Errors: a slave id outside 1..=247, a quantity outside the function's range, or a register
/// range past 0xFFFF.
pub fn encode_request(slave: u8, req: &Request) -> Result<Vec<u8>, RtuError> {
    check_slave(slave)?;
    let fc = req.function();
    let mut out = vec![slave, fc];
    match req {
        Request::ReadHolding { start, qty } | Request::ReadInput { start, qty } => {
            check_range(fc, *start, usize::from(*qty), MAX_READ_QTY)?;
            push_be(&mut out, *start);
            push_be(&mut out, *qty);
        }
        Request::WriteSingle { addr, value } => {
            push_be(&mut out, *addr);
            push_be(&mut out, *value);
        }
        Request::WriteMultiple { start, values } => {
            check_range(fc, *start, values.len(), MAX_WRITE_QTY)?;
            push_be(&mut out, *start);
            // The length fits: checked above (≤ 123).
            push_be(&mut out, values.len() as u16);
            out.push((values.len() * 2) as u8);
            for v in values {
                push_be(&mut out, *v);
            }
        }
    }
    crc::append_crc(&mut out);
    Ok(out)
}

/// Encode a response ADU (the server side, used by the emulated device).
///
/// Errors: a read reply with more than 125 registers, or a slave id outside 1..=247.
pub fn encode_response(slave: u8, resp: &Response) -> Result<Vec<u8>, RtuError> {
    check_slave(slave)?;
    let mut out = vec![slave];
    match resp {
        Response::ReadHolding(values) | Response::ReadInput(values) => {
            let fc = if matches!(resp, Response::ReadHolding(_)) {
                FC_READ_HOLDING
            } else {
                FC_READ_INPUT
            };
            if values.is_empty() || values.len() > usize::from(MAX_READ_QTY) {
                return Err(RtuError::Quantity {
                    function: fc,
                    qty: values.len(),
                    max: MAX_READ_QTY,
                });
            }
            out.push(fc);
            out.push((values.len() * 2) as u8);
            for v in values {
                push_be(&mut out, *v);
            }
        }
        Response::WriteSingle { addr, value } => {
            out.push(FC_WRITE_SINGLE);
            push_be(&mut out, *addr);
            push_be(&mut out, *value);
        }
        Response::WriteMultiple { start, qty } => {
            out.push(FC_WRITE_MULTIPLE);
            push_be(&mut out, *start);
            push_be(&mut out, *qty);
        }
        Response::Exception { function, code } => {
            out.push(function | 0x80);
            out.push(code.to_byte());
        }
    }
    crc::append_crc(&mut out);
    Ok(out)
}

fn checked_body(frame: &[u8], min_len: usize) -> Result<&[u8], RtuError> {
    if frame.len() < min_len.max(4) {
        return Err(RtuError::Malformed(frame.to_vec(), "too short"));
    }
    if !crc::crc_ok(frame) {
        return Err(RtuError::Crc(frame.to_vec()));
    }
    Ok(&frame[..frame.len() - 2])
}

/// Decode a whole request ADU (with CRC) into its slave id and request.
pub fn decode_request(frame: &[u8]) -> Result<(u8, Request), RtuError> {
    let body = checked_body(frame, 8)?;
    let (slave, fc) = (body[0], body[1]);
    let bad = |why| RtuError::Malformed(frame.to_vec(), why);
    let req = match fc {
        FC_READ_HOLDING | FC_READ_INPUT | FC_WRITE_SINGLE => {
            if body.len() != 6 {
                return Err(bad("wrong length for function"));
            }
            let (a, b) = (be(body, 2), be(body, 4));
            match fc {
                FC_READ_HOLDING => Request::ReadHolding { start: a, qty: b },
                FC_READ_INPUT => Request::ReadInput { start: a, qty: b },
                _ => Request::WriteSingle { addr: a, value: b },
            }
        }
        FC_WRITE_MULTIPLE => {
            if body.len() < 7 {
                return Err(bad("too short for write multiple"));
            }
            let (start, qty, count) = (be(body, 2), be(body, 4), usize::from(body[6]));
            if count != usize::from(qty) * 2 || body.len() != 7 + count {
                return Err(bad("byte count does not match quantity"));
            }
            let values = (0..usize::from(qty)).map(|i| be(body, 7 + 2 * i)).collect();
            Request::WriteMultiple { start, values }
        }
        other => return Err(RtuError::UnsupportedFunction(other)),
    };
    Ok((slave, req))
}

/// Decode a whole response ADU (with CRC) into its slave id and response.
pub fn decode_response(frame: &[u8]) -> Result<(u8, Response), RtuError> {
    let body = checked_body(frame, 5)?;
    let (slave, fc) = (body[0], body[1]);
    let bad = |why| RtuError::Malformed(frame.to_vec(), why);
    let resp = match fc {
        FC_READ_HOLDING | FC_READ_INPUT => {
            let count = usize::from(body[2]);
            if count % 2 != 0 || body.len() != 3 + count {
                return Err(bad("byte count does not match frame length"));
            }
            let values = (0..count / 2).map(|i| be(body, 3 + 2 * i)).collect();
            if fc == FC_READ_HOLDING {
                Response::ReadHolding(values)
            } else {
                Response::ReadInput(values)
            }
        }
        FC_WRITE_SINGLE | FC_WRITE_MULTIPLE => {
            if body.len() != 6 {
                return Err(bad("wrong length for function"));
            }
            let (a, b) = (be(body, 2), be(body, 4));
            if fc == FC_WRITE_SINGLE {
                Response::WriteSingle { addr: a, value: b }
            } else {
                Response::WriteMultiple { start: a, qty: b }
            }
        }
        f if f & 0x80 != 0 => {
            if body.len() != 3 {
                return Err(bad("wrong length for an exception reply"));
            }
            Response::Exception {
                function: f & 0x7F,
                code: ExceptionCode::from_byte(body[2]),
            }
        }
        other => return Err(RtuError::UnsupportedFunction(other)),
    };
    Ok((slave, resp))
}

/// Minimum silence between two frames on a real line: 3.5 character times at `baud` with
/// `bits_per_char` bits per character (start + data + parity + stop, 11 for 8E1), or the fixed
/// 1.75 ms the Modbus serial-line guide prescribes above 19200 baud.
///
/// t₃.₅ = 3.5 · bits_per_char / baud (s).
pub fn inter_frame_silence(baud: u32, bits_per_char: u32) -> std::time::Duration {
    if baud > 19_200 || baud == 0 {
        std::time::Duration::from_micros(1750)
    } else {
        std::time::Duration::from_secs_f64(3.5 * f64::from(bits_per_char) / f64::from(baud))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect()
    }

    // Byte vectors from the Modbus application protocol specification (V1.1b3, section 6) with
    // the RTU CRCs of the serial-line implementation guide.

    #[test]
    fn read_holding_registers_spec_example() {
        let req = Request::ReadHolding {
            start: 0x006B,
            qty: 3,
        };
        let wire = hex("11 03 00 6B 00 03 76 87");
        assert_eq!(encode_request(0x11, &req).unwrap(), wire);
        assert_eq!(decode_request(&wire).unwrap(), (0x11, req));
        let resp = Response::ReadHolding(vec![0xAE41, 0x5652, 0x4340]);
        let wire = hex("11 03 06 AE 41 56 52 43 40 49 AD");
        assert_eq!(encode_response(0x11, &resp).unwrap(), wire);
        assert_eq!(decode_response(&wire).unwrap(), (0x11, resp));
    }

    #[test]
    fn read_input_registers_spec_example() {
        let req = Request::ReadInput {
            start: 0x0008,
            qty: 1,
        };
        let wire = hex("11 04 00 08 00 01 B2 98");
        assert_eq!(encode_request(0x11, &req).unwrap(), wire);
        assert_eq!(decode_request(&wire).unwrap(), (0x11, req));
        let resp = Response::ReadInput(vec![0x000A]);
        let wire = hex("11 04 02 00 0A F8 F4");
        assert_eq!(encode_response(0x11, &resp).unwrap(), wire);
        assert_eq!(decode_response(&wire).unwrap(), (0x11, resp));
    }

    #[test]
    fn write_single_register_spec_example() {
        let req = Request::WriteSingle {
            addr: 0x0001,
            value: 0x0003,
        };
        let wire = hex("11 06 00 01 00 03 9A 9B");
        assert_eq!(encode_request(0x11, &req).unwrap(), wire);
        assert_eq!(decode_request(&wire).unwrap(), (0x11, req));
        let resp = Response::WriteSingle {
            addr: 0x0001,
            value: 0x0003,
        };
        assert_eq!(encode_response(0x11, &resp).unwrap(), wire);
        assert_eq!(decode_response(&wire).unwrap(), (0x11, resp));
    }

    #[test]
    fn write_multiple_registers_spec_example() {
        let req = Request::WriteMultiple {
            start: 0x0001,
            values: vec![0x000A, 0x0102],
        };
        let wire = hex("11 10 00 01 00 02 04 00 0A 01 02 C6 F0");
        assert_eq!(encode_request(0x11, &req).unwrap(), wire);
        assert_eq!(decode_request(&wire).unwrap(), (0x11, req));
        let resp = Response::WriteMultiple { start: 1, qty: 2 };
        let wire = hex("11 10 00 01 00 02 12 98");
        assert_eq!(encode_response(0x11, &resp).unwrap(), wire);
        assert_eq!(decode_response(&wire).unwrap(), (0x11, resp));
    }

    #[test]
    fn exception_replies_carry_typed_codes() {
        // Spec example: function 0x01 to slave 0x0A, illegal data address.
        let wire = hex("0A 81 02 B0 53");
        let (slave, resp) = decode_response(&wire).unwrap();
        assert_eq!(slave, 0x0A);
        assert_eq!(
            resp,
            Response::Exception {
                function: 0x01,
                code: ExceptionCode::IllegalDataAddress
            }
        );
        for (code, typed) in [
            (1, ExceptionCode::IllegalFunction),
            (2, ExceptionCode::IllegalDataAddress),
            (3, ExceptionCode::IllegalDataValue),
            (4, ExceptionCode::ServerDeviceFailure),
            (6, ExceptionCode::Other(6)),
        ] {
            let r = Response::Exception {
                function: FC_WRITE_MULTIPLE,
                code: typed,
            };
            let wire = encode_response(0x11, &r).unwrap();
            assert_eq!(wire[1], 0x90);
            assert_eq!(wire[2], code);
            assert_eq!(decode_response(&wire).unwrap(), (0x11, r));
        }
        assert_eq!(
            encode_response(
                0x11,
                &Response::Exception {
                    function: 0x03,
                    code: ExceptionCode::IllegalDataAddress
                }
            )
            .unwrap(),
            hex("11 83 02 C1 34")
        );
    }

    #[test]
    fn bad_quantities_and_ids_are_rejected() {
        let too_many = Request::ReadHolding { start: 0, qty: 126 };
        assert!(matches!(
            encode_request(1, &too_many),
            Err(RtuError::Quantity { qty: 126, .. })
        ));
        let zero = Request::WriteMultiple {
            start: 0,
            values: vec![],
        };
        assert!(matches!(
            encode_request(1, &zero),
            Err(RtuError::Quantity { .. })
        ));
        let past_end = Request::ReadInput {
            start: 0xFFFF,
            qty: 2,
        };
        assert!(matches!(
            encode_request(1, &past_end),
            Err(RtuError::AddressOverflow { .. })
        ));
        assert_eq!(
            encode_request(0, &Request::ReadInput { start: 0, qty: 1 }),
            Err(RtuError::SlaveId(0))
        );
        assert_eq!(
            encode_request(248, &Request::ReadInput { start: 0, qty: 1 }),
            Err(RtuError::SlaveId(248))
        );
    }

    #[test]
    fn corrupted_and_truncated_frames_are_errors() {
        let mut wire = hex("11 03 06 AE 41 56 52 43 40 49 AD");
        wire[4] ^= 0x10;
        assert!(matches!(decode_response(&wire), Err(RtuError::Crc(_))));
        assert!(matches!(
            decode_response(&hex("11 03")),
            Err(RtuError::Malformed(..))
        ));
        // Byte count says 4, frame carries 6 data bytes (with a valid CRC).
        let mut bad = hex("11 03 04 AE 41 56 52 43 40");
        crc::append_crc(&mut bad);
        assert!(matches!(
            decode_response(&bad),
            Err(RtuError::Malformed(..))
        ));
        let mut unknown = hex("11 2B 0E 01 00");
        crc::append_crc(&mut unknown);
        assert_eq!(
            decode_response(&unknown),
            Err(RtuError::UnsupportedFunction(0x2B))
        );
    }

    #[test]
    fn silence_follows_the_serial_line_guide() {
        // 9600 baud 8E1: 11 bits per char, 3.5 chars ≈ 4.01 ms.
        let t = inter_frame_silence(9600, 11).as_secs_f64();
        assert!((t - 3.5 * 11.0 / 9600.0).abs() < 1e-9);
        assert_eq!(
            inter_frame_silence(115_200, 11),
            std::time::Duration::from_micros(1750)
        );
    }
}
