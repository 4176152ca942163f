//! `shaker api schema`: the JSON Schema of the daemon's control API, derived from its Rust types
//! ([`crate::service::api_types`], [`crate::service::types`]) with `schemars`, so it cannot drift
//! from what the daemon parses and sends. docs/api.md explains the protocol; the committed copy
//! is docs/api-schema.json (a test fails when the types change and it does not).
//!
//! The document is JSON Schema 2020-12. `$defs` holds every message type; the root accepts any
//! line of the protocol (a request line, a reply, an event). `x-methods` maps each method to the role
//! it needs, whether it is audited, and its reply's definition (`subscribe`: also the events that
//! follow); `x-max-line-bytes` is the longest request line the daemon reads. Requests are described as the daemon reads them (fields with defaults optional),
//! replies and events as it writes them (every field it always sends required).

use schemars::generate::{Contract, SchemaGenerator, SchemaSettings};
use schemars::{JsonSchema, Schema};
use serde_json::{Map, Value, json};

use crate::service::api_types::{
    Audit, Empty, History, MAX_LINE, Moved, NewItem, Queue, Queued, Removed, Reply, Request, Status,
};
use crate::service::auth;
use crate::service::guard::InjectedFault;
use crate::service::types::Event;

#[derive(Debug, clap::Subcommand)]
pub enum ApiCommand {
    /// Print the JSON Schema of every request, reply and event of the daemon's API (the file
    /// docs/api-schema.json; the protocol is explained in docs/api.md).
    Schema,
}

pub fn run(cmd: ApiCommand) -> anyhow::Result<()> {
    match cmd {
        ApiCommand::Schema => {
            println!("{}", schema_text()?);
            Ok(())
        }
    }
}

/// The schema as `shaker api schema` prints it (and docs/api-schema.json holds it).
pub fn schema_text() -> anyhow::Result<String> {
    Ok(serde_json::to_string_pretty(&api_schema()?)?)
}

/// One request of every method (the parameters are placeholders: only the method matters).
fn every_method() -> Vec<Request> {
    vec![
        Request::Status,
        Request::QueueGet,
        Request::QueueItemAdd {
            item: NewItem {
                name: None,
                protocol_text: String::new(),
                protocol_path: None,
                seed: None,
                resume: None,
            },
        },
        Request::QueueItemRemove { uid: String::new() },
        Request::QueueItemMove {
            uid: String::new(),
            pos: 0,
        },
        Request::QueueStart,
        Request::QueueStop,
        Request::RePause,
        Request::ReResume,
        Request::ReAbort { reason: None },
        Request::Estop,
        Request::HistoryGet,
        Request::AuditGet,
        Request::Subscribe,
        Request::InjectFault {
            fault: InjectedFault::AccelDropout,
        },
    ]
}

/// The reply a successful request of this method gets (a refusal or a failure is always the
/// `EmptyReply` with `success: false`), as the server builds it (`service::shared`,
/// `service::queue`), and the description of its body.
fn reply_schema(req: &Request, g: &mut SchemaGenerator) -> (Schema, Option<String>) {
    match req {
        Request::Status => reply::<Status>(g),
        Request::QueueGet => reply::<Queue>(g),
        Request::QueueItemAdd { .. } => reply::<Queued>(g),
        Request::QueueItemRemove { .. } => reply::<Removed>(g),
        Request::QueueItemMove { .. } => reply::<Moved>(g),
        Request::HistoryGet => reply::<History>(g),
        Request::AuditGet => reply::<Audit>(g),
        Request::QueueStart
        | Request::QueueStop
        | Request::RePause
        | Request::ReResume
        | Request::ReAbort { .. }
        | Request::Estop
        | Request::Subscribe
        | Request::InjectFault { .. } => (g.subschema_for::<Reply<Empty>>(), None),
    }
}

/// `Reply<T>`'s schema (its body flattened beside `success` and `msg`) and `T`'s description,
/// which the flattening drops.
fn reply<T: JsonSchema>(g: &mut SchemaGenerator) -> (Schema, Option<String>) {
    let body = generator(Contract::Serialize).into_root_schema_for::<T>();
    let about = body
        .get("description")
        .and_then(Value::as_str)
        .map(str::to_owned);
    (g.subschema_for::<Reply<T>>(), about)
}

fn generator(contract: Contract) -> SchemaGenerator {
    SchemaSettings::draft2020_12()
        .with(|s| s.contract = contract)
        .into_generator()
}

/// Adds `from`'s definitions to `defs`; a name defined differently by both is an error (the
/// request and the reply side would then need distinct names).
fn merge(defs: &mut Map<String, Value>, from: Map<String, Value>) -> anyhow::Result<()> {
    for (name, schema) in from {
        match defs.get(&name) {
            Some(old) if *old != schema => {
                anyhow::bail!("`{name}` differs between what the daemon reads and what it writes")
            }
            _ => {
                defs.insert(name, schema);
            }
        }
    }
    Ok(())
}

/// `RequestLine`: a request as it is sent, `Request` with the line's own keys beside `method`:
/// `id` (echoed in the reply) and `token` (the credential on TCP). The server takes them off
/// before it reads the `Request` ([`crate::service::api::parse_request`]), so `Request` itself
/// refuses them.
fn request_line(defs: &Map<String, Value>) -> anyhow::Result<Value> {
    let mut line = defs
        .get("Request")
        .cloned()
        .ok_or_else(|| anyhow::anyhow!("no Request in the schema"))?;
    let alts = line
        .get_mut("oneOf")
        .and_then(Value::as_array_mut)
        .ok_or_else(|| anyhow::anyhow!("Request is not a oneOf"))?;
    for alt in alts {
        let props = alt
            .get_mut("properties")
            .and_then(Value::as_object_mut)
            .ok_or_else(|| anyhow::anyhow!("a Request alternative has no properties"))?;
        props.insert(
            "id".into(),
            json!({"description": "Any JSON value; the reply carries it back."}),
        );
        props.insert(
            "token".into(),
            json!({"type": ["string", "null"], "description": "On TCP: one of the daemon's \
                tokens (`shaker token show`); ignored on the unix socket."}),
        );
    }
    line["description"] =
        json!("A request line as sent: a Request, with `id` and (on TCP) `token` beside `method`.");
    Ok(line)
}

/// The API's JSON Schema.
pub fn api_schema() -> anyhow::Result<Value> {
    let mut reads = generator(Contract::Deserialize);
    // Puts `Request` (and what it refers to) in the definitions; `RequestLine` wraps it.
    let _ = reads.subschema_for::<Request>();
    let mut writes = generator(Contract::Serialize);
    let event = writes.subschema_for::<Event>().to_value();
    let error = writes.subschema_for::<Reply<Empty>>().to_value();
    let mut methods = Map::new();
    let mut replies: Vec<Value> = Vec::new();
    let mut about: Vec<(String, String)> = Vec::new();
    for req in every_method() {
        let name = auth::method_name(&req);
        let (reply, body) = reply_schema(&req, &mut writes);
        let reply = reply.to_value();
        if let (Some(body), Some(r)) = (body, reply["$ref"].as_str()) {
            let def = r.trim_start_matches("#/$defs/").to_string();
            about.push((def, format!("The reply to {body}")));
        }
        if !replies.contains(&reply) {
            replies.push(reply.clone());
        }
        let mut m = json!({
            "role": auth::needed_role(&req).name(),
            "audited": auth::changes_state(&req),
            "reply": reply,
            "error": error,
        });
        if req == Request::Subscribe {
            m["events"] = event.clone();
        }
        methods.insert(name, m);
    }
    let mut defs = Map::new();
    merge(&mut defs, reads.take_definitions(true))?;
    merge(&mut defs, writes.take_definitions(true))?;
    about.push((
        "EmptyReply".into(),
        "The reply of a method without fields, and every refusal or failure of any method \
         (`success: false`, `msg` says why)."
            .into(),
    ));
    for (def, text) in about {
        if let Some(Value::Object(d)) = defs.get_mut(&def) {
            d.insert("description".into(), Value::String(text));
        }
    }
    let line = request_line(&defs)?;
    defs.insert("RequestLine".into(), line);
    let mut any_line = vec![json!({"$ref": "#/$defs/RequestLine"}), event];
    any_line.extend(replies);
    Ok(json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "shaker daemon control API",
        "description": format!(
            "Newline-delimited JSON over the daemon's unix socket or loopback TCP listener \
             (docs/api.md). A request line is a Request object, plus an optional `id` (any JSON \
             value, echoed in the reply) and, on TCP, `token` (one of the daemon's tokens); at \
             most {MAX_LINE} bytes. Each request gets one reply line: `success`, `msg` and the \
             method's fields (x-methods); after a successful `subscribe` the connection carries \
             one Event a line. Generated by `shaker api schema` from the daemon's types; do \
             not edit."
        ),
        "anyOf": any_line,
        "x-max-line-bytes": MAX_LINE,
        "x-methods": methods,
        "$defs": defs,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    const REGENERATE: &str = "cargo run --bin shaker -- api schema > docs/api-schema.json";

    /// The committed schema is what the types give now.
    #[test]
    fn the_committed_schema_is_the_types_schema() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/api-schema.json");
        let committed = std::fs::read_to_string(path)
            .unwrap_or_else(|e| panic!("{path}: {e}; make it with `{REGENERATE}`"));
        let now = schema_text().expect("schema") + "\n";
        assert!(
            committed == now,
            "docs/api-schema.json is not the schema of the API's types: the types changed and \
             the file did not. Regenerate it with `{REGENERATE}` (and the Python client's \
             types with `python3 -m shaker_client.codegen` in python/) and commit both"
        );
    }

    /// Every method of `Request` has its entry in `x-methods` (a new variant without one in
    /// `every_method` fails here; one without a reply fails to compile in `reply_schema`).
    #[test]
    fn every_request_variant_is_listed() {
        let schema = api_schema().expect("schema");
        let mut in_enum: Vec<String> = schema["$defs"]["Request"]["oneOf"]
            .as_array()
            .expect("Request is a oneOf")
            .iter()
            .map(|v| {
                v["properties"]["method"]["const"]
                    .as_str()
                    .expect("method const")
                    .to_string()
            })
            .collect();
        in_enum.sort();
        let mut listed: Vec<String> = schema["x-methods"]
            .as_object()
            .expect("x-methods")
            .keys()
            .cloned()
            .collect();
        listed.sort();
        assert_eq!(in_enum, listed);
    }

    /// Replies the daemon builds validate structurally: a `status` reply has the flattened
    /// body beside `success` and `msg`, and the schema says so.
    #[test]
    fn replies_are_flat_in_the_schema() {
        let schema = api_schema().expect("schema");
        let status = &schema["$defs"]["StatusReply"];
        let props = status["properties"].as_object().expect("properties");
        for key in ["success", "msg", "manager_state", "queue_started", "run"] {
            assert!(props.contains_key(key), "{key} missing: {status}");
        }
    }
}
