//! The reader on random bytes, random truncations and random corruptions of real files: a
//! typed error or a result, never a panic; truncations after the header always recover.
//! (The cargo-fuzz target in `fuzz/` explores the same path far longer.)

use pcm_log::{
    CommandMsg, Compression, FileStatus, LogFile, Logger, LoggerOptions, PositionMsg,
    PositionSource, ReadOptions,
};
use proptest::prelude::*;
use std::sync::OnceLock;

/// A small complete log per compression, written once.
fn files() -> &'static [(Vec<u8>, u64, usize); 3] {
    static FILES: OnceLock<[(Vec<u8>, u64, usize); 3]> = OnceLock::new();
    FILES.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let one = |c: Compression| {
            let path = dir.path().join("f.mcap");
            let mut log =
                Logger::create(&path, LoggerOptions::default().with_compression(c)).unwrap();
            for k in 0..30u64 {
                log.command(k, &CommandMsg::unfiltered([k as f64; 6]))
                    .unwrap();
                log.position(
                    k,
                    &PositionMsg::new([1.0, 2.0, f64::NAN], PositionSource::Tracker),
                )
                .unwrap();
                if k % 10 == 9 {
                    log.flush().unwrap();
                }
            }
            // Length of the file once the first flush hit the disk is not known here; record the
            // header end instead: magic (8) + header record.
            let stats = log.finish().unwrap();
            let bytes = std::fs::read(&path).unwrap();
            let header_end = 8 + 9 + u64::from_le_bytes(bytes[9..17].try_into().unwrap()) as usize;
            (bytes, stats.messages, header_end)
        };
        [
            one(Compression::None),
            one(Compression::Zstd),
            one(Compression::Lz4),
        ]
    })
}

/// Read everything; return (messages, status) or the error text.
fn read_all(bytes: Vec<u8>, check_crcs: bool) -> Result<(u64, FileStatus), String> {
    let opts = ReadOptions {
        max_chunk_bytes: 1 << 20,
        check_crcs,
    };
    let file = LogFile::from_bytes("input", bytes, opts).map_err(|e| e.to_string())?;
    let mut it = file.messages();
    let mut n = 0;
    for m in it.by_ref() {
        m.map_err(|e| e.to_string())?;
        n += 1;
    }
    let status = it.status().ok_or("no status after a clean end")?;
    let s = file.summary().map_err(|e| e.to_string())?;
    assert_eq!(s.messages, n, "summary and iteration agree");
    Ok((n, status))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        if let Err(e) = read_all(bytes, true) {
            prop_assert!(e.contains("input"), "error names the file: {e}");
        }
    }

    #[test]
    fn random_bytes_after_the_magic_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..600),
        header in any::<bool>(),
    ) {
        let f = &files()[1].0;
        let mut data = if header { f[..files()[1].2].to_vec() } else { f[..8].to_vec() };
        data.extend_from_slice(&bytes);
        if let Err(e) = read_all(data, true) {
            prop_assert!(e.contains("input"), "{e}");
        }
    }

    #[test]
    fn truncations_recover_a_prefix(which in 0usize..3, cut in 0.0f64..1.0) {
        let (bytes, total, header_end) = &files()[which];
        let len = header_end + ((bytes.len() - header_end) as f64 * cut) as usize;
        let (n, status) = read_all(bytes[..len].to_vec(), true)
            .map_err(|e| TestCaseError::fail(format!("len {len}: {e}")))?;
        prop_assert!(n <= *total);
        match status {
            FileStatus::CutOff { at_byte, .. } => prop_assert!(at_byte as usize <= len),
            FileStatus::Complete => prop_assert_eq!(len, bytes.len()),
        }
    }

    #[test]
    fn corruptions_never_panic(
        which in 0usize..3,
        edits in proptest::collection::vec((0.0f64..1.0, any::<u8>()), 1..8),
        check_crcs in any::<bool>(),
    ) {
        let (bytes, total, _) = &files()[which];
        let mut data = bytes.clone();
        for (at, v) in edits {
            let i = ((data.len() - 1) as f64 * at) as usize;
            data[i] = v;
        }
        match read_all(data, check_crcs) {
            // A corruption that keeps every length consistent can still read (e.g. a flipped
            // digit inside a message when CRCs are off); never more messages than written.
            Ok((n, _)) => prop_assert!(n <= *total),
            Err(e) => prop_assert!(e.contains("input"), "{e}"),
        }
    }
}
