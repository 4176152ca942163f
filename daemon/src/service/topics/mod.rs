//! The topics a run publishes and their schemas, shared by the recording ([`super::recorder`])
//! and the live view ([`super::live_view`]), which register the same channels in the same
//! order: Foxglove's published JSON schemas for camera frames and the layer, the daemon's own
//! (with required fields) for the rest, and the protobuf `shaker.AccelBlock` ([`accel`]).

mod accel;

pub use accel::{AccelBlockProto, accel_descriptor_set, decode_accel, encode_accel};

use serde_json::{Value, json};

/// Foxglove's JSON schema of `foxglove.RawImage` (`@foxglove/schemas` 2.1.0, unchanged).
pub const FOXGLOVE_RAW_IMAGE: &str = include_str!("../../../schemas/foxglove/RawImage.json");
/// Foxglove's JSON schema of `foxglove.SceneUpdate` (`@foxglove/schemas` 2.1.0, unchanged).
pub const FOXGLOVE_SCENE_UPDATE: &str = include_str!("../../../schemas/foxglove/SceneUpdate.json");

/// Channel topics and their schema names, in the order they are registered.
pub const TOPICS: [(&str, &str); 10] = [
    ("/control", "shaker.ControlUpdate"),
    ("/accel", "shaker.AccelBlock"),
    ("/protocol/events", "shaker.ProtocolEvent"),
    ("/protocol/trials", "shaker.TrialOutcome"),
    ("/camera/image", "foxglove.RawImage"),
    ("/camera/phase", "shaker.PhaseMeasurement"),
    ("/scan/results", "shaker.ScanResult"),
    ("/layer/scene", "foxglove.SceneUpdate"),
    ("/safety", "shaker.SafetyEvent"),
    ("/audit", "shaker.AuditEvent"),
];

/// (schema encoding, schema data, message encoding) of a schema name.
pub fn schema(name: &str) -> (&'static str, Vec<u8>, &'static str) {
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
            "description": "An observation of the layer (gas region, moving fraction; through the camera on the simulated layer also the crystal)",
            "properties": {"t_s": num, "value": {"type": "object",
                "properties": {"crystal": {"type": "object",
                    "description": "The crystalline phase in the observation's two frames (ψ6 regions of beads at rest)",
                    "properties": {
                        "crystal_fraction": {"type": "number", "minimum": 0, "maximum": 1},
                        "regions": int, "area_cm2": {"type": "number", "minimum": 0},
                        "largest_region_beads": int,
                        "mean_abs_psi6": {"type": "number", "minimum": 0, "maximum": 1},
                        "at_rest_fraction": {"type": "number", "minimum": 0, "maximum": 1}},
                    "required": ["crystal_fraction", "regions", "area_cm2",
                        "largest_region_beads", "mean_abs_psi6", "at_rest_fraction"],
                    "additionalProperties": false}}}},
            "required": ["t_s", "value"],
            "additionalProperties": false}),
        "shaker.ScanResult" => json!({"type": "object", "title": name,
            "description": "A frequency's thresholds, or the scan's results",
            "additionalProperties": true}),
        "shaker.AuditEvent" => json!({"type": "object", "title": name,
            "description": "A request to the daemon, accepted or refused: who, from where, what, when",
            "properties": {
                "when_unix_s": num, "who": {"type": "string"},
                "via": {"enum": ["unix", "tcp", "signal"]}, "address": opt_str,
                "role": {"enum": ["watching", "operating", null]}, "what": {"type": "string"},
                "detail": opt_str, "accepted": {"type": "boolean"}, "msg": {"type": "string"},
                "run": opt_str},
            "required": ["when_unix_s", "who", "via", "address", "role", "what", "detail",
                "accepted", "msg", "run"],
            "additionalProperties": false}),
        _ => json!({"type": "object"}),
    }
}
