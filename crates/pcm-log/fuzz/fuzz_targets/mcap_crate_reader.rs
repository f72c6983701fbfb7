//! The mcap crate's own in-memory readers on arbitrary bytes: does it panic or allocate on
//! bogus lengths? (pcm-log does not rely on them; this target documents why.)
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(stream) = mcap::MessageStream::new(data) {
        for m in stream {
            if m.is_err() {
                break;
            }
        }
    }
    if let Ok(reader) = mcap::read::LinearReader::new(data) {
        for r in reader {
            if r.is_err() {
                break;
            }
        }
    }
    let _ = mcap::Summary::read(data);
});
