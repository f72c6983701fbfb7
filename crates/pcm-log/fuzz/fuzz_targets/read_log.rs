//! Drive pcm-log's whole reading path (open, summary, message iteration, JSON decoding) with
//! arbitrary bytes. Anything but a panic, a hang or a huge allocation is fine.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pcm_log::{LogFile, ReadOptions};

fuzz_target!(|data: &[u8]| {
    let opts = ReadOptions {
        // Keep decompression bombs small under the fuzzer's memory limit.
        max_chunk_bytes: 4 << 20,
        check_crcs: true,
    };
    let Ok(file) = LogFile::from_bytes("fuzz", data.to_vec(), opts.clone()) else {
        return;
    };
    let _ = file.summary();
    for m in file.messages() {
        match m {
            Ok(m) => {
                let _ = m.json();
            }
            Err(e) => {
                let _ = e.to_string();
            }
        }
    }
    // The same without CRC checks, so mutations inside chunks reach the inner record walker.
    let unchecked = ReadOptions {
        check_crcs: false,
        ..opts
    };
    if let Ok(file) = LogFile::from_bytes("fuzz", data.to_vec(), unchecked) {
        let _ = file.summary();
    }
});
