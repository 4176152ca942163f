//! One open MCAP file: channels registered, items written on their topics, flushed, finished.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde_json::{Value, json};

use super::clock::{Clock, stamp};
use super::error::{RecorderError, file_err};
use crate::service::config::RecorderConfig;
use crate::service::live_view::LiveView;
use crate::service::sink::RecItem;
use crate::service::topics::encode_accel;
use crate::service::topics::{TOPICS, schema};
use crate::service::types::Event;

pub(super) const ACCEL: usize = 1;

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
            RecItem::Audit(a) => self.put(9, None, &to(a)),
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
pub(super) fn scene_update(ns: u64, d: f64, positions_m: &[[f64; 3]], moving: &[bool]) -> Value {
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

pub(super) fn to<T: serde::Serialize>(v: &T) -> Value {
    serde_json::to_value(v).unwrap_or(Value::Null)
}
