//! Fuzz the streaming Modbus RTU frame decoder and the ADU decoders: any bytes, cut into reads
//! at positions chosen by the input itself, in both directions. Invariants: no panic, every
//! frame returned has a valid CRC, the buffer stays bounded, and decoding a returned frame
//! never panics (it may be an error).
#![no_main]

use libfuzzer_sys::fuzz_target;
use pcm_hw::rtu::crc::crc_ok;
use pcm_hw::rtu::decoder::{Direction, FrameDecoder};
use pcm_hw::rtu::{decode_request, decode_response, MAX_ADU_LEN};

fuzz_target!(|data: &[u8]| {
    if data.is_empty() {
        return;
    }
    // First byte: read size 1..=32.
    let chunk = usize::from(data[0] % 32) + 1;
    let bytes = &data[1..];
    for dir in [Direction::Requests, Direction::Responses] {
        let mut d = FrameDecoder::new(dir);
        for piece in bytes.chunks(chunk) {
            d.push(piece);
            while let Some(f) = d.next_frame() {
                assert!(crc_ok(&f));
                assert!(f.len() <= MAX_ADU_LEN);
                let _ = decode_request(&f);
                let _ = decode_response(&f);
            }
            assert!(d.pending().len() <= MAX_ADU_LEN + chunk);
        }
        while d.resync().is_some() {}
    }
    let _ = decode_request(bytes);
    let _ = decode_response(bytes);
});
