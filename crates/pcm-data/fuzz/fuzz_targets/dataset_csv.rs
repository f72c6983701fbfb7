//! The babbling-dataset CSV parser on arbitrary bytes: it may reject them, never panic, and what
//! it accepts is finite with increasing time.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pcm_data::Dataset;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(ds) = Dataset::from_reader(data, Path::new("fuzz.csv")) {
        assert!(ds.t.windows(2).all(|w| w[0] < w[1]));
        assert!(ds.u.iter().flatten().chain(ds.x.iter().flatten()).all(|v| v.is_finite()));
    }
});
