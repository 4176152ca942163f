//! The recorder's unit tests: encodings, time base, files written, torn and removed.

use std::collections::BTreeMap;

use super::{clock::*, recording::*, repair::*};
use crate::service::config::RecorderConfig;
use crate::service::sink::RecItem;
use crate::service::topics::*;

#[test]
fn base64_matches_rfc4648_vectors() {
    for (i, o) in [
        ("", ""),
        ("f", "Zg=="),
        ("fo", "Zm8="),
        ("foo", "Zm9v"),
        ("foob", "Zm9vYg=="),
        ("fooba", "Zm9vYmE="),
        ("foobar", "Zm9vYmFy"),
    ] {
        assert_eq!(base64(i.as_bytes()), o);
    }
}

fn block(t0_s: f64, samples_g: Vec<f64>) -> RecItem {
    RecItem::Accel {
        block: shaker_drivers::AccelBlock {
            t0_s,
            sample_rate_hz: 10_000.0,
            samples_g,
        },
        full_scale_g: Some(5.0),
    }
}

#[test]
fn accel_blocks_keep_every_sample_bit_exact() {
    // The simulated ADC: 16 bits over ±5 g, 0.01 g noise, 2 g at 80 Hz.
    let mut sh = shaker_sim::shaker::SimShaker::new(Default::default(), 3).unwrap();
    use shaker_drivers::{Accelerometer, DriveSource};
    sh.set_frequency_hz(80.0).unwrap();
    sh.set_amplitude_volts(1.0).unwrap();
    sh.set_output(true).unwrap();
    for _ in 0..20 {
        let b = sh.read_block().unwrap();
        for fs in [Some(sh.full_scale_g()), None] {
            let bytes = encode_accel(&b, fs);
            let (m, back) = decode_accel(&bytes).unwrap();
            assert!(!m.codes_i16_planes.is_empty(), "on the ADC grid");
            assert_eq!(back.len(), b.samples_g.len());
            for (x, y) in b.samples_g.iter().zip(&back) {
                assert_eq!(x.to_bits(), y.to_bits());
            }
            // Two bytes a sample, before compression (JSON takes ~18).
            assert!(bytes.len() < 2 * b.samples_g.len() + 40, "{}", bytes.len());
        }
    }
    // Samples on no grid are kept as doubles.
    let odd = shaker_drivers::AccelBlock {
        t0_s: 0.0,
        sample_rate_hz: 1.0,
        samples_g: vec![0.1, std::f64::consts::PI, 1e-300],
    };
    let (m, back) = decode_accel(&encode_accel(&odd, None)).unwrap();
    assert!(m.codes_i16_planes.is_empty());
    assert_eq!(back, odd.samples_g);
}

#[test]
fn log_times_never_go_back_across_rig_clocks() {
    let mut c = Clock::new(1_000_000_000);
    assert_eq!(c.at(Some(0.5)), 1_500_000_000);
    assert_eq!(c.at(None), 1_500_000_000);
    // A new shaker's clock starts at 0 again: it continues from the last time logged.
    c.new_epoch();
    assert_eq!(c.at(Some(0.0)), 1_500_000_000);
    assert_eq!(c.at(Some(0.25)), 1_750_000_000);
    // Something stamped earlier on the current clock is logged no earlier than before.
    assert_eq!(c.at(Some(0.1)), 1_750_000_000);
}

fn cfg() -> RecorderConfig {
    RecorderConfig {
        chunk_bytes: 1024,
        ..RecorderConfig::default()
    }
}

#[test]
fn a_recording_reads_back_with_every_channel_and_the_provenance() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    let prov = BTreeMap::from([("seed".to_string(), "7".to_string())]);
    let mut r = Recording::create(&path, &cfg(), &prov, 5_000_000_000).unwrap();
    for i in 0..50 {
        r.write(&block(i as f64 * 0.01, vec![0.5; 100])).unwrap();
    }
    r.write(&RecItem::Frame(shaker_drivers::Frame {
        t_s: 0.5,
        width: 2,
        height: 2,
        mm_per_px: 1.0,
        pixels: vec![0, 64, 128, 255],
    }))
    .unwrap();
    r.finish(&BTreeMap::new()).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(summary.chunk_indexes.len() > 1, "small chunks: several");
    assert_eq!(summary.channels.len(), TOPICS.len());
    let msgs: Vec<_> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    assert_eq!(msgs.len(), 51);
    assert_eq!(msgs[0].log_time, 5_000_000_000);
    assert_eq!(msgs[50].log_time, 5_500_000_000);
    let (_, s) = decode_accel(&msgs[3].data).unwrap();
    assert_eq!(s, vec![0.5; 100]);
    let meta = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "provenance")
        .unwrap();
    let m = mcap::read::metadata(&bytes, meta).unwrap();
    assert_eq!(m.metadata["seed"], "7");
    // Never over an existing file.
    assert!(Recording::create(&path, &cfg(), &prov, 0).is_err());
}

#[test]
fn a_torn_file_is_repaired_with_its_complete_chunks_and_a_summary() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("torn.mcap");
    let mut r = Recording::create(&path, &cfg(), &BTreeMap::new(), 1).unwrap();
    for i in 0..40 {
        r.write(&block(i as f64 * 0.05, vec![0.25; 500])).unwrap();
        if i % 10 == 9 {
            r.flush().unwrap();
        }
    }
    // Written but not flushed: the unfinished chunk, as a SIGKILL leaves it.
    r.write(&block(9.0, vec![0.25; 500])).unwrap();
    std::mem::forget(r);
    let before = std::fs::read(&path).unwrap();
    assert!(mcap::Summary::read(&before).is_err() || !before.ends_with(mcap::MAGIC));
    let rep = repair(&path, &cfg()).unwrap().expect("repaired");
    assert_eq!(rep.messages, 40);
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    assert_eq!(summary.stats.unwrap().message_count, 40);
    assert!(
        summary
            .metadata_indexes
            .iter()
            .any(|m| m.name == "recovered")
    );
    assert_eq!(mcap::MessageStream::new(&bytes).unwrap().count(), 40);
    // A second repair leaves the good file alone.
    assert_eq!(repair(&path, &cfg()).unwrap(), None);
    assert_eq!(end_log_ns(&path), Some(1 + 39 * 50_000_000));
}

#[test]
fn a_removed_file_is_a_write_failure() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gone.mcap");
    let mut r = Recording::create(&path, &cfg(), &BTreeMap::new(), 1).unwrap();
    r.write(&block(0.0, vec![0.0; 10])).unwrap();
    r.flush().unwrap();
    std::fs::remove_file(&path).unwrap();
    r.write(&block(0.1, vec![0.0; 10])).unwrap();
    let e = r.flush().unwrap_err().to_string();
    assert!(e.contains("removed") && e.contains("gone.mcap"), "{e}");
    assert!(check_runs_dir(dir.path()).is_ok());
    let not_dir = dir.path().join("file");
    std::fs::write(&not_dir, b"x").unwrap();
    let e = check_runs_dir(&not_dir).unwrap_err();
    assert!(e.contains("not writable") && e.contains("file"), "{e}");
}
