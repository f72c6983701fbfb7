//! Fuzz the tracker datagram parser in every format. Invariants: no panic; an accepted frame
//! has a finite timestamp, and a frame accepted as valid has finite coordinates.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pcm_hw::config::TrackerFormat;
use pcm_hw::tracker::parse_datagram;

fuzz_target!(|data: &[u8]| {
    for f in [TrackerFormat::Json, TrackerFormat::Csv, TrackerFormat::Auto] {
        if let Ok(s) = parse_datagram(data, f) {
            assert!(s.t_s.is_finite());
            assert!(!s.valid || s.pos.iter().all(|v| v.is_finite()));
        }
    }
});
