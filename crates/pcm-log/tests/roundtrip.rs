//! Write logs with every channel and read them back: complete files through their summary,
//! cut-off files by recovery.

use pcm_log::{
    ArmScene, ChannelId, CommandMsg, Compression, Direction, EpisodeMsg, FileStatus,
    FrameTransform, LogFile, Logger, LoggerOptions, PositionMsg, PositionSource, ReadError,
    ReadOptions, SafetyKind, SafetyMsg, SceneUpdate, TargetMsg,
};
use std::path::Path;

/// Write `steps` control periods on every channel; return the number of messages.
fn write_all_channels(log: &mut Logger, steps: u64) -> u64 {
    let mut n = 0;
    for k in 0..steps {
        let t = k * 1_000_000; // 1 kHz
        let p = k as f64;
        log.command(
            t,
            &CommandMsg::filtered([p, 1., 2., 3., 4., f64::NAN], [p, 1., 2., 3., 4., 0.]),
        )
        .unwrap();
        log.pressure(t, [p; 6]).unwrap();
        log.position(t, &PositionMsg::new([p, -p, 830.0], PositionSource::Twin))
            .unwrap();
        log.raw_frame(t, Direction::Rx, &[1, 2, k as u8]).unwrap();
        n += 4;
        if k % 5 == 0 {
            // The arm's Foxglove scene: one /scene and one /tf.
            let s1: Vec<[f64; 3]> = (0..10).map(|i| [0.0, 0.0, 41.5 * i as f64]).collect();
            let s2: Vec<[f64; 3]> = (0..10).map(|i| [p, 0.0, 373.5 + 41.5 * i as f64]).collect();
            let muscles = vec![s1.clone(); 6];
            let scene = ArmScene {
                sections: [&s1, &s2],
                muscles: &muscles,
                tip_rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                target: Some([0.0, 80.0, 740.0]),
                trail: &[[p, -p, 830.0]],
                shape: "test shape",
                trail_source: "test",
            };
            log.arm_scene(t, &scene).unwrap();
            n += 2;
        }
        if k % 10 == 0 {
            log.target(t, &TargetMsg::new([0.0, 80.0, 740.0])).unwrap();
            log.safety(
                t,
                &SafetyMsg {
                    kind: SafetyKind::Info,
                    from: None,
                    to: "armed".into(),
                    reason: format!("step {k}"),
                },
            )
            .unwrap();
            log.metrics(t, "test", k, &[("loss", 1.0 / (k as f64)), ("kl", 0.01)])
                .unwrap();
            log.episode(
                t,
                &EpisodeMsg {
                    episode: k / 10,
                    task: None,
                    steps: 10,
                    ret: -p,
                    final_distance_mm: Some(p),
                    final_error_mm: Some([p, 0.0, -p]),
                },
            )
            .unwrap();
            n += 4;
        }
    }
    n
}

fn write_file(path: &Path, compression: Compression, steps: u64) -> u64 {
    let opts = LoggerOptions::default()
        .with_compression(compression)
        .with_metadata("command", "test");
    let mut log = Logger::create(path, opts).unwrap();
    let n = write_all_channels(&mut log, steps);
    let stats = log.finish().unwrap();
    assert_eq!(stats.messages, n);
    // Idempotent.
    assert_eq!(log.finish().unwrap(), stats);
    n
}

#[test]
fn complete_files_round_trip_for_every_compression() {
    let dir = tempfile::tempdir().unwrap();
    for c in [Compression::None, Compression::Zstd, Compression::Lz4] {
        let path = dir.path().join(format!("{c:?}.mcap"));
        let n = write_file(&path, c, 50);
        let file = LogFile::open(&path).unwrap();
        assert!(file.has_footer());
        let s = file.summary().unwrap();
        assert_eq!(s.status, FileStatus::Complete);
        assert_eq!(s.messages, n);
        assert_eq!(s.channels.len(), ChannelId::ALL.len());
        let cmd = s.channel("/pcm/command").unwrap();
        assert_eq!(cmd.messages, 50);
        assert_eq!(cmd.schema, "pcm.Command");
        assert_eq!(cmd.message_encoding, "json");
        let rate = cmd.rate_hz.unwrap();
        assert!((rate - 1000.0).abs() < 1e-6, "{rate}");
        assert_eq!(s.start_ns, Some(0));
        assert_eq!(s.end_ns, Some(49_000_000));
        assert!(s
            .metadata
            .iter()
            .any(|(name, m)| name == "pcm" && m["command"] == "test"));
        // Every message parses as the typed struct of its channel.
        let mut last = 0;
        for m in file.messages() {
            let m = m.unwrap();
            assert!(m.log_time >= last);
            last = m.log_time;
            let v = m.json().unwrap();
            match ChannelId::from_topic(m.topic()).unwrap() {
                ChannelId::Command => {
                    let c: CommandMsg = serde_json::from_value(v).unwrap();
                    assert!(c.requested_kpa[5].is_nan());
                    assert!(c.limited);
                }
                ChannelId::Position => {
                    let p: PositionMsg = serde_json::from_value(v).unwrap();
                    assert_eq!(p.z, 830.0);
                }
                ChannelId::Scene => {
                    let u: SceneUpdate = serde_json::from_value(v).unwrap();
                    let s2 = u.entity("section2").unwrap();
                    assert_eq!(s2.lines[0].points.len(), 10);
                    assert!((s2.lines[0].points[9].z - 0.747).abs() < 1e-12);
                    assert_eq!(s2.meta("shape"), Some("test shape"));
                    assert_eq!(s2.timestamp.to_ns(), m.log_time);
                    assert_eq!(u.entity("muscles").unwrap().lines.len(), 6);
                }
                ChannelId::Tf => {
                    let tf: FrameTransform = serde_json::from_value(v).unwrap();
                    assert_eq!(tf.parent_frame_id, "base");
                    assert!((tf.translation.z - 0.747).abs() < 1e-12);
                }
                _ => assert!(v.is_object()),
            }
        }
    }
}

#[test]
fn log_times_are_kept_non_decreasing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.mcap");
    let mut log = Logger::create(&path, LoggerOptions::default()).unwrap();
    log.pressure(100, [0.0; 6]).unwrap();
    log.pressure(50, [1.0; 6]).unwrap();
    log.pressure(200, [2.0; 6]).unwrap();
    let stats = log.finish().unwrap();
    assert_eq!(stats.clamped_times, 1);
    let file = LogFile::open(&path).unwrap();
    let msgs: Vec<_> = file.messages().map(|m| m.unwrap()).collect();
    let times: Vec<u64> = msgs.iter().map(|m| m.log_time).collect();
    assert_eq!(times, vec![100, 100, 200]);
    assert_eq!(msgs[1].publish_time, 50);
}

#[test]
fn time_based_flush_runs_inside_log_calls() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flush.mcap");
    let opts = LoggerOptions {
        flush_interval: std::time::Duration::ZERO,
        ..LoggerOptions::default()
    };
    let mut log = Logger::create(&path, opts).unwrap();
    for k in 0..5 {
        log.pressure(k, [0.0; 6]).unwrap();
        // Each message was handed to the OS: the file, as it is now, recovers all of them.
        let bytes = std::fs::read(&path).unwrap();
        let s = LogFile::from_bytes("live", bytes, ReadOptions::default())
            .unwrap()
            .summary()
            .unwrap();
        assert_eq!(s.messages, k + 1);
        assert!(matches!(s.status, FileStatus::CutOff { .. }));
    }
    assert_eq!(log.stats().flushes, 5);
    let mut slow = Logger::create(dir.path().join("slow.mcap"), LoggerOptions::default()).unwrap();
    for k in 0..5 {
        slow.pressure(k, [0.0; 6]).unwrap();
    }
    assert_eq!(slow.stats().flushes, 0, "no flush within the 1 s interval");
}

#[test]
fn writing_after_finish_is_an_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.mcap");
    let mut log = Logger::create(&path, LoggerOptions::default()).unwrap();
    log.finish().unwrap();
    let err = log.pressure(0, [0.0; 6]).unwrap_err();
    assert!(err.to_string().contains("already finished"), "{err}");
    log.flush().unwrap();
    assert!(log.is_finished());
}

#[test]
fn drop_finishes_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.mcap");
    {
        let mut log = Logger::create(&path, LoggerOptions::default()).unwrap();
        log.pressure(0, [0.0; 6]).unwrap();
    }
    let s = LogFile::open(&path).unwrap().summary().unwrap();
    assert_eq!(s.status, FileStatus::Complete);
    assert_eq!(s.messages, 1);
}

#[test]
fn create_in_a_missing_directory_names_the_file() {
    let err = Logger::create("/nonexistent/dir/x.mcap", LoggerOptions::default()).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/dir/x.mcap"), "{err}");
}

/// Messages up to the last flush, in a file cut at every possible length after the flush.
#[test]
fn every_prefix_of_a_flushed_file_recovers_what_was_flushed() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cut.mcap");
    let opts = LoggerOptions::default().with_compression(Compression::Lz4);
    let mut log = Logger::create(&path, opts).unwrap();
    for k in 0..20 {
        log.pressure(k, [k as f64; 6]).unwrap();
    }
    log.flush().unwrap();
    let flushed_len = std::fs::metadata(&path).unwrap().len() as usize;
    for k in 20..40 {
        log.pressure(k, [k as f64; 6]).unwrap();
    }
    log.finish().unwrap();
    let full = std::fs::read(&path).unwrap();
    let mut cut_offs = 0;
    for len in flushed_len..full.len() {
        let file = LogFile::from_bytes("cut", full[..len].to_vec(), ReadOptions::default())
            .unwrap_or_else(|e| panic!("len {len}: {e}"));
        let s = file.summary().unwrap_or_else(|e| panic!("len {len}: {e}"));
        assert!(s.messages >= 20, "len {len}: {}", s.messages);
        match s.status {
            FileStatus::CutOff {
                at_byte, file_len, ..
            } => {
                assert!(at_byte <= len as u64 && file_len == len as u64);
                cut_offs += 1;
            }
            FileStatus::Complete => panic!("len {len} reported complete"),
        }
    }
    assert_eq!(cut_offs, full.len() - flushed_len);
    // Shorter than the header: an error, not a cut-off file.
    for len in 1..20 {
        assert!(
            LogFile::from_bytes("short", full[..len].to_vec(), ReadOptions::default()).is_err(),
            "len {len}"
        );
    }
}

#[test]
fn bad_inputs_give_typed_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ok.mcap");
    write_file(&path, Compression::Zstd, 30);
    let good = std::fs::read(&path).unwrap();
    let open = |bytes: Vec<u8>| {
        LogFile::from_bytes("x", bytes, ReadOptions::default()).and_then(|f| f.summary())
    };
    assert!(matches!(open(Vec::new()), Err(ReadError::Empty { .. })));
    assert!(matches!(
        open(b"hello world, not mcap".to_vec()),
        Err(ReadError::NotMcap { .. })
    ));
    assert!(matches!(
        open(good[..5].to_vec()),
        Err(ReadError::TruncatedHeader { .. })
    ));
    assert!(matches!(
        open(good[..12].to_vec()),
        Err(ReadError::TruncatedHeader { .. })
    ));
    let missing = LogFile::open(dir.path().join("missing.mcap")).unwrap_err();
    assert!(
        matches!(missing, ReadError::Io { .. }) && missing.to_string().contains("missing.mcap")
    );

    // Find the first chunk (opcode 0x06) after the header and metadata.
    let chunk_at = first_chunk(&good);
    // Corrupt one byte of compressed data in the middle of the chunk: the CRC or zstd catches it.
    let mut bad_crc = good.clone();
    let body_len =
        u64::from_le_bytes(good[chunk_at + 1..chunk_at + 9].try_into().unwrap()) as usize;
    bad_crc[chunk_at + 9 + body_len - 3] ^= 0x55;
    let e = open(bad_crc).unwrap_err();
    assert!(
        matches!(
            e,
            ReadError::BadChunkCrc { .. } | ReadError::BadChunk { .. }
        ),
        "{e}"
    );
    // Corrupt the uncompressed-size field (chunk header byte 16 of the body).
    let mut bad_size = good.clone();
    bad_size[chunk_at + 9 + 16 + 3] ^= 0x01;
    let e = open(bad_size).unwrap_err();
    assert!(matches!(e, ReadError::BadChunk { .. }), "{e}");
    // Corrupt the chunk record's length in a complete file: the walk leaves the record grid.
    let mut bad_len = good.clone();
    bad_len[chunk_at + 1 + 6] = 0x40;
    let e = open(bad_len).unwrap_err();
    assert!(e.to_string().contains("byte"), "{e}");
    // An absurd uncompressed size is refused before any allocation.
    let mut huge = good.clone();
    huge[chunk_at + 9 + 16 + 7] = 0x7f;
    let e = open(huge).unwrap_err();
    assert!(matches!(e, ReadError::ChunkTooLarge { .. }), "{e}");
    // A 4 GiB compression-name length (the mcap crate's parser would reserve it): refused.
    let mut huge_string = good.clone();
    huge_string[chunk_at + 9 + 28..chunk_at + 9 + 32].copy_from_slice(&[0xff; 4]);
    let e = open(huge_string).unwrap_err();
    assert!(
        e.to_string()
            .contains("chunk compression declares 4294967295 bytes"),
        "{e}"
    );
    // Damaged footer.
    let mut bad_footer = good.clone();
    let n = bad_footer.len();
    bad_footer[n - 8 - 29] = 0x07;
    assert!(matches!(open(bad_footer), Err(ReadError::BadFooter { .. })));
    // Damaged summary (CRC).
    let mut bad_summary = good.clone();
    bad_summary[n - 8 - 29 - 10] ^= 0xff;
    assert!(matches!(
        open(bad_summary),
        Err(ReadError::BadSummary { .. })
    ));
}

fn first_chunk(data: &[u8]) -> usize {
    let mut pos = 8;
    loop {
        let len = u64::from_le_bytes(data[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if data[pos] == 0x06 {
            return pos;
        }
        pos += 9 + len;
    }
}
