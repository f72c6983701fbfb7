//! CRC-16/MODBUS, the frame check of Modbus RTU.

/// CRC-16/MODBUS of `bytes`: polynomial 0x8005 processed bit-reversed (0xA001), initial value
/// 0xFFFF, no final XOR. On the wire the CRC is sent low byte first.
///
/// For each byte b: crc ^= b; then 8 times: crc = (crc >> 1) ^ (0xA001 if the shifted-out bit was 1).
/// Check value: `crc16(b"123456789") == 0x4B37`.
pub fn crc16(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in bytes {
        crc ^= u16::from(b);
        for _ in 0..8 {
            let lsb = crc & 1;
            crc >>= 1;
            if lsb != 0 {
                crc ^= 0xA001;
            }
        }
    }
    crc
}

/// Append the CRC of `frame` to it, low byte first (the Modbus RTU order).
pub fn append_crc(frame: &mut Vec<u8>) {
    let crc = crc16(frame);
    frame.extend_from_slice(&crc.to_le_bytes());
}

/// True when the last two bytes of `frame` are the CRC (low byte first) of the bytes before them.
pub fn crc_ok(frame: &[u8]) -> bool {
    if frame.len() < 3 {
        return false;
    }
    let (body, tail) = frame.split_at(frame.len() - 2);
    crc16(body) == u16::from_le_bytes([tail[0], tail[1]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_value_of_the_catalogue() {
        assert_eq!(crc16(b"123456789"), 0x4B37);
    }

    #[test]
    fn empty_input_is_the_initial_value() {
        assert_eq!(crc16(&[]), 0xFFFF);
    }

    #[test]
    fn spec_example_read_holding_request() {
        // Modbus application protocol / serial line guide example: slave 0x11, read holding
        // registers from 0x006B, 3 registers; CRC 0x8776 sent as 76 87.
        let mut f = vec![0x11, 0x03, 0x00, 0x6B, 0x00, 0x03];
        append_crc(&mut f);
        assert_eq!(f, [0x11, 0x03, 0x00, 0x6B, 0x00, 0x03, 0x76, 0x87]);
        assert!(crc_ok(&f));
        f[3] ^= 0x01;
        assert!(!crc_ok(&f));
    }

    #[test]
    fn short_frames_never_pass() {
        assert!(!crc_ok(&[]));
        assert!(!crc_ok(&[0xFF, 0xFF]));
    }
}
