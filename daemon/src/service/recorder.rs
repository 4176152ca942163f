//! The recorder: one MCAP file per run attempt, written on its own thread.
//!
//! **No run without its recording.** The control thread opens the file before anything moves and
//! waits for the answer: a file that cannot be created fails the run with the drive never on. A
//! write or flush that fails mid-run (disk full, a file-size limit, the file removed or replaced
//! under the daemon) is reported to the run's flags, and the guard stops the drive at the next
//! control update as it does for a sensor fault; the journal (a separate file) keeps the trials.
//!
//! **Files that open anywhere.** Chunked and compressed (zstd by default); the open chunk is
//! closed and flushed every `flush_ms`, so after a SIGKILL every chunk but the one being written is
//! intact. A file without its summary and footer (killed daemon, full disk) is repaired by
//! [`repair`] as `mcap recover` does: every record of the complete chunks is copied into a new file
//! that gets a summary and a footer, which then replaces the torn one. The daemon does this at
//! start for every recording of its history.
//!
//! **One time base per run.** Log times are nanoseconds since the Unix epoch: an attempt starts at
//! the wall clock (or just after the previous attempt's last message, whichever is later) and runs
//! on the rig's clock from there. Each new instrument clock (a scan makes one simulated shaker per
//! frequency, each starting at 0) continues from the last time logged, so log times never go back
//! within a run, across its frequencies or across its attempts.
//!
//! **Schemas.** Camera frames are `foxglove.RawImage` and the simulated layer
//! `foxglove.SceneUpdate`, JSON-encoded under Foxglove's published JSON schemas (the files in
//! `daemon/schemas/foxglove/`, as the npm package `@foxglove/schemas` 2.1.0 ships them; CI checks
//! them against that package and validates every message). The daemon's own JSON channels have
//! schemas with their required fields. Raw accelerometer blocks (`shaker.AccelBlock`) are protobuf:
//! the ADC codes as 16-bit integers (every sample, bit-exact), see [`AccelBlockProto`].
//!
//! Provenance (config, protocol text, seed, shaker version) is a metadata record written first.
//! The MCAP writing is the `mcap` crate's own writer rather than the Foxglove SDK's sink: the SDK
//! logs fire-and-forget, and here a failed write must stop the drive.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use super::config::RecorderConfig;
use super::guard::RunFlags;
use super::live_view::LiveView;
use super::sink::{RecItem, RecMsg};
use super::types::{Event, unix_now_s};

/// Foxglove's JSON schema of `foxglove.RawImage` (`@foxglove/schemas` 2.1.0, unchanged).
pub const FOXGLOVE_RAW_IMAGE: &str = include_str!("../../schemas/foxglove/RawImage.json");
/// Foxglove's JSON schema of `foxglove.SceneUpdate` (`@foxglove/schemas` 2.1.0, unchanged).
pub const FOXGLOVE_SCENE_UPDATE: &str = include_str!("../../schemas/foxglove/SceneUpdate.json");

/// Channel topics and their schema names, in the order they are registered.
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

const ACCEL: usize = 1;

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("recording {path}: {message}")]
    File { path: PathBuf, message: String },
}

fn file_err(path: &Path, e: &dyn std::fmt::Display) -> RecorderError {
    RecorderError::File {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

/// (schema encoding, schema data, message encoding) of a schema name.
pub(crate) fn schema(name: &str) -> (&'static str, Vec<u8>, &'static str) {
    match name {
        "shaker.AccelBlock" => ("protobuf", accel_descriptor_set(), "protobuf"),
        "foxglove.RawImage" => ("jsonschema", FOXGLOVE_RAW_IMAGE.as_bytes().to_vec(), "json"),
        "foxglove.SceneUpdate" => (
            "jsonschema",
            FOXGLOVE_SCENE_UPDATE.as_bytes().to_vec(),
            "json",
        ),
        _ => {
            let s = serde_json::to_vec(&shaker_schema(name)).unwrap_or_default();
            ("jsonschema", s, "json")
        }
    }
}

/// The daemon's own JSON schemas, with their required fields.
pub fn shaker_schema(name: &str) -> Value {
    let num = json!({"type": "number"});
    let int = json!({"type": "integer", "minimum": 0});
    let opt_str = json!({"type": ["string", "null"]});
    match name {
        "shaker.ControlUpdate" => json!({"type": "object", "title": name,
            "description": "One control update: Γ target and measured (demodulated by the guard), drive",
            "properties": {
                "update": int, "t_s": num, "freq_hz": num, "gamma_target_g": num,
                "gamma_measured_g": num, "drive_volts": num, "output_on": {"type": "boolean"},
                "latency_us": num, "late_us": num},
            "required": ["update", "t_s", "freq_hz", "gamma_target_g", "gamma_measured_g",
                "drive_volts", "output_on", "latency_us", "late_us"],
            "additionalProperties": false}),
        "shaker.ProtocolEvent" => json!({"type": "object", "title": name,
            "description": "A protocol or service event as published to subscribers",
            "properties": {"event": {"type": "string"}, "uid": opt_str},
            "required": ["event"],
            "additionalProperties": true}),
        "shaker.SafetyEvent" => json!({"type": "object", "title": name,
            "description": "A safety action (watchdog, interlock, abort, e-stop, recording failure)",
            "properties": {
                "event": {"const": "safety"}, "uid": opt_str, "kind": {"type": "string"},
                "reason": {"type": "string"}, "update": {"type": ["integer", "null"], "minimum": 0},
                "estop": {"type": "object", "properties": {
                    "source": {"type": "string"}, "requested_unix_s": num,
                    "drive_zero_after_ms": {"type": ["number", "null"]}},
                    "required": ["source", "requested_unix_s", "drive_zero_after_ms"],
                    "additionalProperties": false}},
            "required": ["event", "uid", "kind", "reason", "update"],
            "additionalProperties": false}),
        "shaker.TrialOutcome" => json!({"type": "object", "title": name,
            "description": "A finished trial: its index and the protocol's record",
            "properties": {"trial": int, "record": {"type": "object"}},
            "required": ["trial", "record"],
            "additionalProperties": false}),
        "shaker.PhaseMeasurement" => json!({"type": "object", "title": name,
            "description": "An observation of the layer (gas region, moving fraction)",
            "properties": {"t_s": num, "value": {"type": "object"}},
            "required": ["t_s", "value"],
            "additionalProperties": false}),
        "shaker.ScanResult" => json!({"type": "object", "title": name,
            "description": "A frequency's thresholds, or the scan's results",
            "additionalProperties": true}),
        _ => json!({"type": "object"}),
    }
}

/// `shaker.AccelBlock` as written (protobuf, proto3):
///
/// ```proto
/// syntax = "proto3";
/// package shaker;
/// message AccelBlock {
///   double t0_s = 1;            // first sample, on the rig's clock, s
///   double sample_rate_hz = 2;
///   uint32 sample_count = 3;
///   double lsb_g = 4;           // samples_g[i] = code[i] * lsb_g, exactly
///   bytes codes_i16_planes = 5; // int16 codes: all low bytes, then all high bytes
///   repeated double samples_g = 6; // instead of codes, when samples are off an int16 grid
/// }
/// ```
///
/// ADC samples are whole multiples of the converter's step, so the codes keep every sample
/// exactly; the two byte planes compress better than interleaved bytes (the high bytes follow
/// the drive slowly, the low bytes carry the noise).
#[derive(Clone, PartialEq, prost::Message)]
pub struct AccelBlockProto {
    #[prost(double, tag = "1")]
    pub t0_s: f64,
    #[prost(double, tag = "2")]
    pub sample_rate_hz: f64,
    #[prost(uint32, tag = "3")]
    pub sample_count: u32,
    #[prost(double, tag = "4")]
    pub lsb_g: f64,
    #[prost(bytes = "vec", tag = "5")]
    pub codes_i16_planes: Vec<u8>,
    #[prost(double, repeated, tag = "6")]
    pub samples_g: Vec<f64>,
}

/// The FileDescriptorSet of [`AccelBlockProto`] (the MCAP schema of `/accel`).
pub fn accel_descriptor_set() -> Vec<u8> {
    use prost::Message as _;
    use prost_types::field_descriptor_proto::{Label, Type};
    use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto};
    let field = |name: &str, number: i32, ty: Type, label: Label| FieldDescriptorProto {
        name: Some(name.into()),
        number: Some(number),
        label: Some(label as i32),
        r#type: Some(ty as i32),
        json_name: Some(name.into()),
        ..Default::default()
    };
    let set = prost_types::FileDescriptorSet {
        file: vec![FileDescriptorProto {
            name: Some("shaker/AccelBlock.proto".into()),
            package: Some("shaker".into()),
            syntax: Some("proto3".into()),
            message_type: vec![DescriptorProto {
                name: Some("AccelBlock".into()),
                field: vec![
                    field("t0_s", 1, Type::Double, Label::Optional),
                    field("sample_rate_hz", 2, Type::Double, Label::Optional),
                    field("sample_count", 3, Type::Uint32, Label::Optional),
                    field("lsb_g", 4, Type::Double, Label::Optional),
                    field("codes_i16_planes", 5, Type::Bytes, Label::Optional),
                    field("samples_g", 6, Type::Double, Label::Repeated),
                ],
                ..Default::default()
            }],
            ..Default::default()
        }],
    };
    set.encode_to_vec()
}

/// The samples as int16 codes of a step `lsb`, if every one is exactly `code * lsb`.
fn codes_on_grid(samples: &[f64], lsb: f64) -> Option<Vec<i16>> {
    if !(lsb.is_finite() && lsb > 0.0) {
        return None;
    }
    samples
        .iter()
        .map(|&x| {
            let c = (x / lsb).round();
            let ok = (-32768.0..=32767.0).contains(&c) && (c * lsb).to_bits() == x.to_bits();
            ok.then_some(c as i16)
        })
        .collect()
}

/// Finds the ADC step of a block: the full scale's 2^-b steps first (b = 8..16, the coarsest
/// that fits), else the smallest step between samples (or a fraction of it); None if the
/// samples are on no int16 grid.
fn find_grid(samples: &[f64], full_scale_g: Option<f64>) -> Option<(f64, Vec<i16>)> {
    if let Some(fs) = full_scale_g.filter(|f| f.is_finite() && *f > 0.0) {
        for bits in 8..=16 {
            let lsb = 2.0 * fs / f64::from(1u32 << bits);
            if let Some(c) = codes_on_grid(samples, lsb) {
                return Some((lsb, c));
            }
        }
    }
    let step = samples
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .chain(samples.iter().map(|x| x.abs()))
        .filter(|d| *d > 0.0)
        .fold(f64::INFINITY, f64::min);
    if step.is_infinite() {
        // All zero (or empty): the codes are zeros on any step.
        return codes_on_grid(samples, 1.0).map(|c| (1.0, c));
    }
    (1..=4).find_map(|k| {
        let lsb = step / f64::from(k);
        codes_on_grid(samples, lsb).map(|c| (lsb, c))
    })
}

/// Encodes an accelerometer block (every sample, bit-exact).
pub fn encode_accel(block: &shaker_drivers::AccelBlock, full_scale_g: Option<f64>) -> Vec<u8> {
    use prost::Message as _;
    let n = block.samples_g.len();
    let mut m = AccelBlockProto {
        t0_s: block.t0_s,
        sample_rate_hz: block.sample_rate_hz,
        sample_count: n as u32,
        ..Default::default()
    };
    match find_grid(&block.samples_g, full_scale_g) {
        Some((lsb, codes)) => {
            m.lsb_g = lsb;
            let mut planes = vec![0u8; 2 * n];
            for (i, c) in codes.iter().enumerate() {
                let [lo, hi] = c.to_le_bytes();
                planes[i] = lo;
                planes[n + i] = hi;
            }
            m.codes_i16_planes = planes;
        }
        None => m.samples_g = block.samples_g.clone(),
    }
    m.encode_to_vec()
}

/// Decodes an `/accel` message back into its samples.
pub fn decode_accel(bytes: &[u8]) -> Result<(AccelBlockProto, Vec<f64>), String> {
    use prost::Message as _;
    let m = AccelBlockProto::decode(bytes).map_err(|e| e.to_string())?;
    let n = m.sample_count as usize;
    let samples = if m.codes_i16_planes.is_empty() && n > 0 {
        m.samples_g.clone()
    } else {
        if m.codes_i16_planes.len() != 2 * n {
            return Err(format!(
                "{} code bytes for {n} samples",
                m.codes_i16_planes.len()
            ));
        }
        (0..n)
            .map(|i| {
                let c = i16::from_le_bytes([m.codes_i16_planes[i], m.codes_i16_planes[n + i]]);
                f64::from(c) * m.lsb_g
            })
            .collect()
    };
    Ok((m, samples))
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

/// A Foxglove `time` from nanoseconds since the epoch.
fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// The run's time base: log time = `base_ns` + `offset_ns` + the rig's clock.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    base_ns: u64,
    offset_ns: u64,
    last_ns: u64,
}

impl Clock {
    /// An attempt's clock, starting at `start_ns`.
    pub fn new(start_ns: u64) -> Self {
        Self {
            base_ns: start_ns,
            offset_ns: 0,
            last_ns: start_ns,
        }
    }
    /// A new rig clock starts (at 0): it continues from the last time logged.
    pub fn new_epoch(&mut self) {
        self.offset_ns = self.last_ns.saturating_sub(self.base_ns);
    }
    /// The log time of something at `t_s` on the rig's clock (None: now, as last logged). Never
    /// earlier than anything logged before.
    pub fn at(&mut self, t_s: Option<f64>) -> u64 {
        if let Some(t) = t_s.filter(|t| t.is_finite() && *t >= 0.0) {
            let ns = self
                .base_ns
                .saturating_add(self.offset_ns)
                .saturating_add((t * 1e9) as u64);
            self.last_ns = self.last_ns.max(ns);
        }
        self.last_ns
    }
    pub fn last_ns(&self) -> u64 {
        self.last_ns
    }
}

/// Nanoseconds since the Unix epoch, now.
pub fn unix_now_ns() -> u64 {
    (unix_now_s() * 1e9) as u64
}

/// An open recording.
pub struct Recording {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// The same open file, to check that the path still names it.
    file: File,
    channels: Vec<u16>,
    sequence: u32,
    clock: Clock,
    messages: u64,
    /// Every message written is also served here (the live view), if one runs.
    live: Option<Arc<LiveView>>,
}

impl Recording {
    /// Creates the file (never over an existing one) and writes schemas, channels and the
    /// provenance. `start_ns` is the attempt's first log time.
    pub fn create(
        path: &Path,
        cfg: &RecorderConfig,
        provenance: &BTreeMap<String, String>,
        start_ns: u64,
    ) -> Result<Self, RecorderError> {
        let err = |e: &dyn std::fmt::Display| file_err(path, e);
        let compression = match cfg.compression.as_str() {
            "lz4" => Some(mcap::Compression::Lz4),
            "none" => None,
            _ => Some(mcap::Compression::Zstd),
        };
        let file = File::create_new(path).map_err(|e| err(&e))?;
        let check = file.try_clone().map_err(|e| err(&e))?;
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
            let (schema_encoding, data, message_encoding) = schema(schema_name);
            let sid = writer
                .add_schema(schema_name, schema_encoding, &data)
                .map_err(|e| err(&e))?;
            let cid = writer
                .add_channel(sid, topic, message_encoding, &BTreeMap::new())
                .map_err(|e| err(&e))?;
            channels.push(cid);
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "provenance".into(),
                metadata: provenance.clone(),
            })
            .map_err(|e| err(&e))?;
        let mut r = Self {
            path: path.to_owned(),
            writer,
            file: check,
            channels,
            sequence: 0,
            clock: Clock::new(start_ns),
            messages: 0,
            live: None,
        };
        // The header, schemas and provenance reach the disk now: a full disk shows here, before
        // the run starts.
        r.flush()?;
        Ok(r)
    }

    fn err(&self, e: &dyn std::fmt::Display) -> RecorderError {
        file_err(&self.path, e)
    }

    /// Serves every message written from here on to the live view as well.
    pub fn with_live_view(mut self, live: Option<Arc<LiveView>>) -> Self {
        self.live = live;
        self
    }

    fn put_bytes(&mut self, topic: usize, log_ns: u64, bytes: &[u8]) -> Result<(), RecorderError> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[topic],
            sequence: self.sequence,
            log_time: log_ns,
            publish_time: log_ns,
        };
        self.writer
            .write_to_known_channel(&header, bytes)
            .map_err(|e| self.err(&e))?;
        self.messages += 1;
        // Served once it is in the file: the live view never shows what the recording lacks.
        if let Some(live) = &self.live {
            live.publish(topic, log_ns, bytes);
        }
        Ok(())
    }

    fn put(&mut self, topic: usize, t_s: Option<f64>, data: &Value) -> Result<(), RecorderError> {
        let log_ns = self.clock.at(t_s);
        let bytes = serde_json::to_vec(data).map_err(|e| self.err(&e))?;
        self.put_bytes(topic, log_ns, &bytes)
    }

    /// The log time of the latest message.
    pub fn last_log_ns(&self) -> u64 {
        self.clock.last_ns()
    }

    /// Writes one item on its channel.
    pub fn write(&mut self, item: &RecItem) -> Result<(), RecorderError> {
        match item {
            RecItem::ClockEpoch => {
                self.clock.new_epoch();
                Ok(())
            }
            RecItem::Control(u) => self.put(0, Some(u.t_s), &to(u)),
            RecItem::Accel {
                block,
                full_scale_g,
            } => {
                let log_ns = self.clock.at(Some(block.t0_s));
                let bytes = encode_accel(block, *full_scale_g);
                self.put_bytes(ACCEL, log_ns, &bytes)
            }
            RecItem::Event(e @ Event::Safety { .. }) => {
                let v = to(e);
                self.put(8, None, &v)?;
                self.put(2, None, &v)
            }
            RecItem::Event(e) => self.put(2, None, &to(e)),
            RecItem::Trial { trial, record } => {
                self.put(3, None, &json!({"trial": trial, "record": record}))
            }
            RecItem::Frame(f) => {
                let ns = self.clock.at(Some(f.t_s));
                self.put(
                    4,
                    Some(f.t_s),
                    &json!({"timestamp": stamp(ns), "frame_id": "plate", "width": f.width,
                        "height": f.height, "encoding": "mono8", "step": f.width,
                        "data": base64(&f.pixels)}),
                )
            }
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
                let ns = self.clock.at(Some(*t_s));
                let scene = scene_update(ns, *bead_diameter_m, positions_m, moving);
                self.put(7, Some(*t_s), &scene)
            }
        }
    }

    /// Closes the open chunk, pushes it to the file and checks that the path still names the
    /// file being written (a removed or replaced file would otherwise go on silently).
    pub fn flush(&mut self) -> Result<(), RecorderError> {
        use std::os::unix::fs::MetadataExt;
        self.writer.flush().map_err(|e| self.err(&e))?;
        let ours = self.file.metadata().map_err(|e| self.err(&e))?;
        match std::fs::metadata(&self.path) {
            Ok(m) if m.dev() == ours.dev() && m.ino() == ours.ino() => Ok(()),
            Ok(_) => Err(self.err(&"the file was replaced by another one while recording")),
            Err(e) => Err(self.err(&format!("the file was removed while recording ({e})"))),
        }
    }

    /// Writes the end metadata, the summary and the footer, and syncs the file.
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
        std::io::Write::flush(&mut inner).map_err(|e| file_err(&path, &e))?;
        inner
            .get_ref()
            .sync_all()
            .map_err(|e| file_err(&path, &e))?;
        Ok(messages)
    }
}

/// The simulated layer as a `foxglove.SceneUpdate`: one entity of spheres (moving beads orange),
/// every field Foxglove's schema requires.
fn scene_update(ns: u64, d: f64, positions_m: &[[f64; 3]], moving: &[bool]) -> Value {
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
    json!({"deletions": [], "entities": [{"timestamp": stamp(ns), "frame_id": "plate",
        "id": "layer", "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false,
        "metadata": [], "arrows": [], "cubes": [], "spheres": spheres, "cylinders": [],
        "lines": [], "triangles": [], "texts": [], "models": []}]})
}

fn to<T: serde::Serialize>(v: &T) -> Value {
    serde_json::to_value(v).unwrap_or(Value::Null)
}

/// Does the file end with the MCAP magic (i.e. has it its footer)?
fn has_footer(path: &Path) -> std::io::Result<bool> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = File::open(path)?;
    let len = f.metadata()?.len();
    if len < 2 * mcap::MAGIC.len() as u64 {
        return Ok(false);
    }
    f.seek(SeekFrom::End(-(mcap::MAGIC.len() as i64)))?;
    let mut tail = [0u8; 8];
    f.read_exact(&mut tail)?;
    Ok(tail == mcap::MAGIC)
}

/// What [`repair`] did to a torn file.
#[derive(Debug, Clone, PartialEq)]
pub struct Repaired {
    pub messages: u64,
    pub bytes_before: u64,
    pub bytes_after: u64,
}

/// Repairs a recording without summary and footer, as `mcap recover` does: every schema, channel,
/// metadata record and message of the complete chunks is copied, in order, into a new file with
/// a summary and a footer, which replaces the torn one. The unfinished chunk at the end (the one
/// being written when the daemon died) is dropped. Files that end in the MCAP magic are left
/// alone (None).
pub fn repair(path: &Path, cfg: &RecorderConfig) -> Result<Option<Repaired>, RecorderError> {
    use mcap::records::Record;
    let err = |e: &dyn std::fmt::Display| file_err(path, e);
    if has_footer(path).map_err(|e| err(&e))? {
        return Ok(None);
    }
    let bytes = std::fs::read(path).map_err(|e| err(&e))?;
    if bytes.len() < mcap::MAGIC.len() || bytes[..mcap::MAGIC.len()] != *mcap::MAGIC {
        return Err(err(
            &"not an MCAP file (no magic at the start); left as it is",
        ));
    }
    let tmp = path.with_extension("mcap.repairing");
    let file = File::create(&tmp).map_err(|e| file_err(&tmp, &e))?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(cfg.chunk_bytes))
        .profile("shaker")
        .compression_threads(0)
        .create(BufWriter::new(file))
        .map_err(|e| file_err(&tmp, &e))?;
    let mut messages = 0u64;
    let mut end_reason = String::from("the file ends cleanly after its last record");
    let reader = mcap::read::ChunkFlattener::new_with_options(
        &bytes,
        enumset::enum_set!(mcap::read::Options::IgnoreEndMagic),
    )
    .map_err(|e| err(&e))?;
    for rec in reader {
        let rec = match rec {
            Ok(r) => r,
            Err(e) => {
                end_reason = format!("torn tail dropped: {e}");
                break;
            }
        };
        let res = match rec {
            Record::Schema { header, data } => w
                .add_schema_with_id(header.id, &header.name, &header.encoding, &data)
                .map(|_| ()),
            Record::Channel(c) => w
                .add_channel_with_id(
                    c.id,
                    c.schema_id,
                    &c.topic,
                    &c.message_encoding,
                    &c.metadata,
                )
                .map(|_| ()),
            Record::Message { header, data } => {
                messages += 1;
                w.write_to_known_channel(&header, &data)
            }
            Record::Metadata(m) => w.write_metadata(&m),
            Record::Attachment { header, data, .. } => w.attach(&mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name.clone(),
                media_type: header.media_type.clone(),
                data: data.clone(),
            }),
            _ => Ok(()),
        };
        res.map_err(|e| file_err(&tmp, &e))?;
    }
    w.write_metadata(&mcap::records::Metadata {
        name: "recovered".into(),
        metadata: BTreeMap::from([
            ("messages_kept".to_string(), messages.to_string()),
            ("bytes_before".to_string(), bytes.len().to_string()),
            ("how".to_string(), end_reason),
            (
                "recovered_unix_s".to_string(),
                format!("{:.3}", unix_now_s()),
            ),
        ]),
    })
    .map_err(|e| file_err(&tmp, &e))?;
    w.finish().map_err(|e| file_err(&tmp, &e))?;
    let mut inner = w.into_inner();
    std::io::Write::flush(&mut inner).map_err(|e| file_err(&tmp, &e))?;
    inner.get_ref().sync_all().map_err(|e| file_err(&tmp, &e))?;
    drop(inner);
    let bytes_after = std::fs::metadata(&tmp)
        .map_err(|e| file_err(&tmp, &e))?
        .len();
    std::fs::rename(&tmp, path).map_err(|e| err(&e))?;
    Ok(Some(Repaired {
        messages,
        bytes_before: bytes.len() as u64,
        bytes_after,
    }))
}

/// The log time of a finished recording's last message (from its summary).
pub fn end_log_ns(path: &Path) -> Option<u64> {
    let bytes = std::fs::read(path).ok()?;
    let summary = mcap::Summary::read(&bytes).ok()??;
    summary.stats.map(|s| s.message_end_time)
}

/// Checks that a new recording can be created in `dir` (creates and removes a probe file).
pub fn check_runs_dir(dir: &Path) -> Result<(), String> {
    let probe = dir.join(format!(".write-probe-{}", std::process::id()));
    let res = std::fs::create_dir_all(dir)
        .and_then(|()| std::fs::write(&probe, b"shaker"))
        .map_err(|e| {
            format!(
                "cannot record: {} is not writable ({e}); nothing was started",
                dir.display()
            )
        });
    let _ = std::fs::remove_file(&probe);
    res
}

/// The recorder thread's body: records until `Shutdown` (or all senders are gone). A failure to
/// write is reported once to `flags` (the guard then stops the drive); the rest of that
/// recording is dropped. `live`: the live view every written message is also served to.
pub fn run(
    rx: Receiver<RecMsg>,
    cfg: RecorderConfig,
    flags: Arc<RunFlags>,
    live: Option<Arc<LiveView>>,
) {
    let flush_every = Duration::from_millis(cfg.flush_ms.max(1));
    let mut open: Option<Recording> = None;
    let mut last_flush = Instant::now();
    let fail = |open: &mut Option<Recording>, e: RecorderError| {
        tracing::error!("{e}; stopping the run");
        flags.recording_failed(e.to_string());
        // The file keeps what reached it; the daemon repairs it at its next start.
        *open = None;
    };
    loop {
        let msg = match rx.recv_timeout(flush_every) {
            Ok(m) => Some(m),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => Some(RecMsg::Shutdown),
        };
        match msg {
            Some(RecMsg::Open {
                path,
                provenance,
                previous,
                done,
            }) => {
                if let Some(r) = open.take() {
                    let _ = r.finish(&BTreeMap::from([(
                        "outcome".to_string(),
                        "closed by the next run's recording".to_string(),
                    )]));
                }
                // After the previous attempts of the same run (repaired if torn).
                let floor = previous
                    .iter()
                    .filter_map(|p| {
                        if let Err(e) = repair(p, &cfg) {
                            tracing::warn!("{e}");
                        }
                        end_log_ns(p)
                    })
                    .max()
                    .unwrap_or(0);
                let start = unix_now_ns().max(floor.saturating_add(1_000_000));
                let res = Recording::create(&path, &cfg, &provenance, start);
                let reply = match res {
                    Ok(r) => {
                        open = Some(r.with_live_view(live.clone()));
                        Ok(())
                    }
                    Err(e) => {
                        tracing::error!("{e}");
                        Err(e.to_string())
                    }
                };
                let _ = done.send(reply);
            }
            Some(RecMsg::Item(item)) => {
                if let Some(r) = &mut open
                    && let Err(e) = r.write(&item)
                {
                    fail(&mut open, e);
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
                fail(&mut open, e);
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
}
