//! Torn recordings (a killed daemon, a full disk) repaired as `mcap recover` does, and the
//! checks before a run records.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use super::error::{RecorderError, file_err};
use crate::service::config::RecorderConfig;
use crate::service::types::unix_now_s;

/// Does the file end with the MCAP magic (i.e. has it its footer)?
pub(super) fn has_footer(path: &Path) -> std::io::Result<bool> {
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
