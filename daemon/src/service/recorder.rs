//! The recorder: one MCAP file per run attempt, written on its own thread.
//!
//! Chunked and compressed (zstd by default). Messages are JSON, each channel with a JSON schema;
//! camera frames use Foxglove's `foxglove.RawImage` and the simulated layer `foxglove.SceneUpdate`,
//! so Foxglove shows them as they are. Provenance (config, protocol text, seed, shaker version) is
//! a metadata record written first, so it survives even a killed daemon. The open chunk is closed
//! and flushed every `flush_ms`, so after a SIGKILL every chunk but the one being written is
//! intact; on a clean end (including SIGINT/SIGTERM) the file gets its summary and footer.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use super::config::RecorderConfig;
use super::sink::{RecItem, RecMsg};
use super::types::Event;

/// Channel topics, in the order they are registered.
pub const TOPICS: [(&str, &str); 9] = [
    ("/control", "shaker.ControlUpdate"),
    ("/accel", "shaker.AccelBlock"),
    ("/protocol/events", "shaker.ProtocolEvent"),
    ("/protocol/trials", "shaker.TrialOutcome"),
    ("/camera/image", "foxglove.RawImage"),
    ("/camera/phase", "shaker.PhaseMeasurement"),
    ("/scan/results", "shaker.ScanResult"),
    ("/layer/scene", "foxglove.SceneUpdate"),
    ("/safety", "shaker.SafetyEvent"),
];

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("recording {path}: {message}")]
    File { path: PathBuf, message: String },
}

fn schema(name: &str) -> Value {
    let num = json!({"type": "number"});
    let time = json!({"type": "object", "title": "time", "properties": {
        "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}}});
    match name {
        "shaker.ControlUpdate" => json!({"type": "object", "title": name, "properties": {
            "update": {"type": "integer"}, "t_s": num, "freq_hz": num, "gamma_target_g": num,
            "gamma_measured_g": num, "drive_volts": num, "output_on": {"type": "boolean"},
            "latency_us": num, "late_us": num}}),
        "shaker.AccelBlock" => json!({"type": "object", "title": name, "properties": {
            "t0_s": num, "sample_rate_hz": num,
            "samples_g": {"type": "array", "items": num}}}),
        "shaker.ProtocolEvent" | "shaker.SafetyEvent" => {
            json!({"type": "object", "title": name, "properties": {
            "event": {"type": "string"}, "uid": {"type": ["string", "null"]}},
            "additionalProperties": true})
        }
        "shaker.TrialOutcome" => json!({"type": "object", "title": name, "properties": {
            "trial": {"type": "integer"}, "record": {"type": "object"}}}),
        "shaker.PhaseMeasurement" => json!({"type": "object", "title": name, "properties": {
            "t_s": num, "value": {"type": "object"}}}),
        "shaker.ScanResult" => json!({"type": "object", "title": name,
            "additionalProperties": true}),
        // Foxglove's own schemas (the fields used here; Foxglove matches on the name).
        "foxglove.RawImage" => json!({"type": "object", "title": name, "properties": {
            "timestamp": time, "frame_id": {"type": "string"},
            "width": {"type": "integer"}, "height": {"type": "integer"},
            "encoding": {"type": "string"}, "step": {"type": "integer"},
            "data": {"type": "string", "contentEncoding": "base64"}}}),
        "foxglove.SceneUpdate" => {
            let vec3 = json!({"type": "object", "properties": {"x": num, "y": num, "z": num}});
            let quat =
                json!({"type": "object", "properties": {"x": num, "y": num, "z": num, "w": num}});
            let color =
                json!({"type": "object", "properties": {"r": num, "g": num, "b": num, "a": num}});
            json!({"type": "object", "title": name, "properties": {
                "deletions": {"type": "array"},
                "entities": {"type": "array", "items": {"type": "object", "properties": {
                    "timestamp": time, "frame_id": {"type": "string"}, "id": {"type": "string"},
                    "lifetime": time, "frame_locked": {"type": "boolean"},
                    "spheres": {"type": "array", "items": {"type": "object", "properties": {
                        "pose": {"type": "object", "properties": {"position": vec3, "orientation": quat}},
                        "size": vec3, "color": color}}}}}}}})
        }
        _ => json!({"type": "object"}),
    }
}

/// Base64 (standard alphabet, padded), for image bytes in JSON.
pub fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (u32::from(c[0]) << 16)
            | (u32::from(*c.get(1).unwrap_or(&0)) << 8)
            | u32::from(*c.get(2).unwrap_or(&0));
        out.push(A[(n >> 18) as usize & 63] as char);
        out.push(A[(n >> 12) as usize & 63] as char);
        out.push(if c.len() > 1 {
            A[(n >> 6) as usize & 63] as char
        } else {
            '='
        });
        out.push(if c.len() > 2 {
            A[n as usize & 63] as char
        } else {
            '='
        });
    }
    out
}

fn stamp(t_s: f64) -> Value {
    let t = t_s.max(0.0);
    json!({"sec": t.floor() as u64, "nsec": ((t - t.floor()) * 1e9) as u64})
}

/// An open recording.
pub struct Recording {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: Vec<u16>,
    sequence: u32,
    last_t_ns: u64,
    messages: u64,
}

impl Recording {
    pub fn create(
        path: &Path,
        cfg: &RecorderConfig,
        provenance: &BTreeMap<String, String>,
    ) -> Result<Self, RecorderError> {
        let err = |e: &dyn std::fmt::Display| RecorderError::File {
            path: path.to_owned(),
            message: e.to_string(),
        };
        let compression = match cfg.compression.as_str() {
            "lz4" => Some(mcap::Compression::Lz4),
            "none" => None,
            _ => Some(mcap::Compression::Zstd),
        };
        let file = File::create(path).map_err(|e| err(&e))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(compression)
            .chunk_size(Some(cfg.chunk_bytes))
            .profile("shaker")
            // No compression worker threads: the machine's cores belong to the control loop.
            .compression_threads(0)
            .create(BufWriter::new(file))
            .map_err(|e| err(&e))?;
        let mut channels = Vec::with_capacity(TOPICS.len());
        for (topic, schema_name) in TOPICS {
            let data = serde_json::to_vec(&schema(schema_name)).map_err(|e| err(&e))?;
            let sid = writer
                .add_schema(schema_name, "jsonschema", &data)
                .map_err(|e| err(&e))?;
            let cid = writer
                .add_channel(sid, topic, "json", &BTreeMap::new())
                .map_err(|e| err(&e))?;
            channels.push(cid);
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "provenance".into(),
                metadata: provenance.clone(),
            })
            .map_err(|e| err(&e))?;
        writer.flush().map_err(|e| err(&e))?;
        Ok(Self {
            path: path.to_owned(),
            writer,
            channels,
            sequence: 0,
            last_t_ns: 0,
            messages: 0,
        })
    }

    fn err(&self, e: &dyn std::fmt::Display) -> RecorderError {
        RecorderError::File {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    fn put(&mut self, topic: usize, t_s: Option<f64>, data: &Value) -> Result<(), RecorderError> {
        if let Some(t) = t_s.filter(|t| t.is_finite() && *t >= 0.0) {
            self.last_t_ns = (t * 1e9) as u64;
        }
        let bytes = serde_json::to_vec(data).map_err(|e| self.err(&e))?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[topic],
            sequence: self.sequence,
            log_time: self.last_t_ns,
            publish_time: self.last_t_ns,
        };
        self.writer
            .write_to_known_channel(&header, &bytes)
            .map_err(|e| self.err(&e))?;
        self.messages += 1;
        Ok(())
    }

    /// Writes one item on its channel.
    pub fn write(&mut self, item: &RecItem) -> Result<(), RecorderError> {
        match item {
            RecItem::Control(u) => self.put(0, Some(u.t_s), &to(u)),
            RecItem::Accel(b) => self.put(
                1,
                Some(b.t0_s),
                &json!({"t0_s": b.t0_s, "sample_rate_hz": b.sample_rate_hz, "samples_g": b.samples_g}),
            ),
            RecItem::Event(e @ Event::Safety { .. }) => {
                let v = to(e);
                self.put(8, None, &v)?;
                self.put(2, None, &v)
            }
            RecItem::Event(e) => self.put(2, None, &to(e)),
            RecItem::Trial { trial, record } => {
                self.put(3, None, &json!({"trial": trial, "record": record}))
            }
            RecItem::Frame(f) => self.put(
                4,
                Some(f.t_s),
                &json!({"timestamp": stamp(f.t_s), "frame_id": "plate", "width": f.width,
                    "height": f.height, "encoding": "mono8", "step": f.width,
                    "data": base64(&f.pixels)}),
            ),
            RecItem::Phase { t_s, value } => {
                self.put(5, Some(*t_s), &json!({"t_s": t_s, "value": value}))
            }
            RecItem::ScanResult(v) => self.put(6, None, v),
            RecItem::Scene {
                t_s,
                bead_diameter_m,
                positions_m,
                moving,
            } => {
                let d = *bead_diameter_m;
                // Positions to 1 µm (a bead is 1.59 mm): a third fewer bytes per scene.
                let um = |v: f64| (v * 1e6).round() / 1e6;
                let spheres: Vec<Value> = positions_m
                    .iter()
                    .zip(moving.iter().chain(std::iter::repeat(&false)))
                    .map(|(p, &m)| {
                        json!({"pose": {"position": {"x": um(p[0]), "y": um(p[1]), "z": um(p[2])},
                            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                            "size": {"x": d, "y": d, "z": d},
                            "color": if m { json!({"r": 1.0, "g": 0.3, "b": 0.1, "a": 1.0}) }
                                     else { json!({"r": 0.6, "g": 0.6, "b": 0.7, "a": 1.0}) }})
                    })
                    .collect();
                self.put(
                    7,
                    Some(*t_s),
                    &json!({"deletions": [], "entities": [{"timestamp": stamp(*t_s),
                        "frame_id": "plate", "id": "layer", "lifetime": stamp(0.0),
                        "frame_locked": false, "spheres": spheres}]}),
                )
            }
        }
    }

    /// Closes the open chunk and pushes it to the file.
    pub fn flush(&mut self) -> Result<(), RecorderError> {
        self.writer.flush().map_err(|e| self.err(&e))
    }

    /// Writes the end metadata, the summary and the footer.
    pub fn finish(mut self, end: &BTreeMap<String, String>) -> Result<u64, RecorderError> {
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: "run_end".into(),
                metadata: end.clone(),
            })
            .map_err(|e| self.err(&e))?;
        self.writer.finish().map_err(|e| self.err(&e))?;
        let (path, messages) = (self.path.clone(), self.messages);
        let mut inner = self.writer.into_inner();
        let file_err = |e: std::io::Error| RecorderError::File {
            path: path.clone(),
            message: e.to_string(),
        };
        std::io::Write::flush(&mut inner).map_err(file_err)?;
        inner.get_ref().sync_all().map_err(file_err)?;
        Ok(messages)
    }
}

fn to<T: serde::Serialize>(v: &T) -> Value {
    serde_json::to_value(v).unwrap_or(Value::Null)
}

/// The recorder thread's body: records until `Shutdown` (or all senders are gone).
pub fn run(rx: Receiver<RecMsg>, cfg: RecorderConfig) {
    let flush_every = Duration::from_millis(cfg.flush_ms.max(1));
    let mut open: Option<Recording> = None;
    let mut last_flush = Instant::now();
    let mut failed = false;
    loop {
        let msg = match rx.recv_timeout(flush_every) {
            Ok(m) => Some(m),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => Some(RecMsg::Shutdown),
        };
        match msg {
            Some(RecMsg::Open { path, provenance }) => {
                if let Some(r) = open.take() {
                    let _ = r.finish(&BTreeMap::from([(
                        "outcome".to_string(),
                        "superseded".to_string(),
                    )]));
                }
                failed = false;
                match Recording::create(&path, &cfg, &provenance) {
                    Ok(r) => open = Some(r),
                    Err(e) => {
                        failed = true;
                        tracing::error!("{e}");
                    }
                }
            }
            Some(RecMsg::Item(item)) => {
                if let Some(r) = &mut open
                    && let Err(e) = r.write(&item)
                    && !failed
                {
                    failed = true;
                    tracing::error!("{e}");
                }
            }
            Some(RecMsg::Close { end, done }) => {
                let res = match open.take() {
                    Some(r) => r.finish(&end).map(|_| ()).map_err(|e| e.to_string()),
                    None => Ok(()),
                };
                if let Err(e) = &res {
                    tracing::error!("{e}");
                }
                if let Some(d) = done {
                    let _ = d.send(res);
                }
            }
            Some(RecMsg::Shutdown) => {
                if let Some(r) = open.take()
                    && let Err(e) = r.finish(&BTreeMap::from([(
                        "outcome".to_string(),
                        "daemon shutdown".to_string(),
                    )]))
                {
                    tracing::error!("{e}");
                }
                return;
            }
            None => {}
        }
        if last_flush.elapsed() >= flush_every {
            if let Some(r) = &mut open
                && let Err(e) = r.flush()
            {
                tracing::error!("{e}");
            }
            last_flush = Instant::now();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn a_recording_reads_back_with_every_channel_and_the_provenance() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let cfg = RecorderConfig {
            chunk_bytes: 1024,
            ..RecorderConfig::default()
        };
        let prov = BTreeMap::from([("seed".to_string(), "7".to_string())]);
        let mut r = Recording::create(&path, &cfg, &prov).unwrap();
        for i in 0..50 {
            r.write(&RecItem::Accel(shaker_drivers::AccelBlock {
                t0_s: i as f64 * 0.01,
                sample_rate_hz: 10_000.0,
                samples_g: vec![0.5; 100],
            }))
            .unwrap();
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
        let n = mcap::MessageStream::new(&bytes).unwrap().count();
        assert_eq!(n, 51);
        let meta = summary
            .metadata_indexes
            .iter()
            .find(|m| m.name == "provenance")
            .unwrap();
        let m = mcap::read::metadata(&bytes, meta).unwrap();
        assert_eq!(m.metadata["seed"], "7");
    }
}
