//! The control API: newline-delimited JSON over a unix socket (and optionally loopback TCP).
//!
//! Modelled on bluesky-queueserver: each request is one JSON object `{"method": ..., "params":
//! {...}, "id": ...}` on one line, each reply one JSON object with `"success"` and `"msg"` (and the
//! request's `id` echoed back); the messages are [`super::api_types`]'s, shared with the client.
//! Methods: `status`, `queue_get`, `queue_item_add`, `queue_item_remove`, `queue_item_move`,
//! `queue_start`, `queue_stop`, `re_pause`, `re_resume`, `re_abort`, `estop`, `history_get`,
//! `subscribe` (the connection then streams events, one JSON object a line) and `inject_fault`
//! (only if the config allows it). Lines are split by tokio-util's `LinesCodec` with a maximum
//! length of [`MAX_LINE`]. A malformed request (not UTF-8, not JSON, not a known method) or an
//! unknown field gets an error reply naming it and the connection stays usable; a line longer
//! than [`MAX_LINE`] gets an error reply and closes the connection. Who may send what is
//! [`super::auth`]'s: unix-socket peers without a role are refused before any request is read;
//! on TCP each request carries a `"token"`; an HTTP request line is refused and closes.

use std::sync::Arc;
use std::time::Duration;

use bytes::BytesMut;
use futures_util::StreamExt;
use serde_json::{Value, json};
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt};
use tokio_util::codec::{Decoder, FramedRead, LinesCodec, LinesCodecError};

pub use super::api_types::{Empty, MAX_LINE, NewItem, Reply, Request, fail};
use super::auth::Peer;

/// What answers the requests of a connection (the service's shared state). It checks each
/// request's credential and role ([`super::auth`]) and audits what it must.
pub trait Handler: Send + Sync + 'static {
    /// Answers one request of `peer` carrying `token` (not `subscribe`: see below).
    fn handle(
        &self,
        peer: &Peer,
        token: Option<String>,
        req: Request,
    ) -> impl std::future::Future<Output = Value> + Send;
    /// A receiver of the event stream, one JSON line per event, if the caller may watch; else
    /// the refusal to send.
    fn subscribe(
        &self,
        peer: &Peer,
        token: Option<String>,
    ) -> impl std::future::Future<Output = Result<tokio::sync::broadcast::Receiver<Arc<str>>, Value>>
    + Send;
    /// A line that is an HTTP request (a browser or a web page on this machine): refused and
    /// audited; the connection is then closed.
    fn refuse_http(
        &self,
        peer: &Peer,
        line: &str,
    ) -> impl std::future::Future<Output = Value> + Send;
}

/// Whether a line is an HTTP request line (`GET / HTTP/1.1`, ...): a browser, or a page making
/// one send a request to the daemon's port, is not a client of this API.
pub fn is_http_request_line(line: &str) -> bool {
    const METHODS: [&str; 9] = [
        "GET ", "POST ", "PUT ", "HEAD ", "DELETE ", "OPTIONS ", "PATCH ", "CONNECT ", "TRACE ",
    ];
    METHODS.iter().any(|m| line.starts_with(m)) && line.contains(" HTTP/")
}

/// One request line as read.
#[derive(Debug, PartialEq)]
enum Line {
    Text(String),
    /// A line that is not UTF-8 (consumed; the next line is read normally).
    NotUtf8,
}

/// `LinesCodec` with its length limit, but a line that is not UTF-8 is a bad request to answer,
/// not the end of the stream (the codec has consumed it, so reading goes on after it).
struct RequestLines(LinesCodec);

impl Decoder for RequestLines {
    type Item = Line;
    type Error = LinesCodecError;
    fn decode(&mut self, buf: &mut BytesMut) -> Result<Option<Line>, LinesCodecError> {
        not_utf8_is_a_line(self.0.decode(buf))
    }
    fn decode_eof(&mut self, buf: &mut BytesMut) -> Result<Option<Line>, LinesCodecError> {
        not_utf8_is_a_line(self.0.decode_eof(buf))
    }
}

fn not_utf8_is_a_line(
    r: Result<Option<String>, LinesCodecError>,
) -> Result<Option<Line>, LinesCodecError> {
    match r {
        Ok(line) => Ok(line.map(Line::Text)),
        Err(LinesCodecError::Io(e)) if e.kind() == std::io::ErrorKind::InvalidData => {
            Ok(Some(Line::NotUtf8))
        }
        Err(e) => Err(e),
    }
}

/// One parsed request line: its id (echoed back), its token (the credential on TCP), and the
/// request or why it is malformed.
#[derive(Debug)]
pub struct Parsed {
    pub id: Value,
    pub token: Option<String>,
    pub request: Result<Request, String>,
}

/// Parses one request line.
pub fn parse_request(line: &[u8]) -> Parsed {
    let bad = |msg: String| Parsed {
        id: Value::Null,
        token: None,
        request: Err(msg),
    };
    let v: Value = match serde_json::from_slice(line) {
        Ok(v) => v,
        Err(e) => return bad(format!("malformed request: {e}")),
    };
    let Value::Object(mut obj) = v else {
        return bad("malformed request: expected a JSON object".into());
    };
    let id = obj.remove("id").unwrap_or(Value::Null);
    let token = match obj.remove("token") {
        None | Some(Value::Null) => None,
        Some(Value::String(t)) => Some(t),
        Some(_) => {
            return Parsed {
                id,
                token: None,
                request: Err("malformed request: \"token\" must be a string".into()),
            };
        }
    };
    let method = obj.get("method").and_then(Value::as_str).map(str::to_owned);
    // `re_abort`'s parameters are all optional, so it may come without any.
    if method.as_deref() == Some("re_abort") && !obj.contains_key("params") {
        obj.insert("params".into(), json!({}));
    }
    let request = serde_json::from_value::<Request>(Value::Object(obj)).map_err(|e| match method {
        None => "malformed request: no \"method\" string".to_string(),
        Some(m) => format!("bad request `{m}`: {e}"),
    });
    Parsed { id, token, request }
}

fn with_id(mut reply: Value, id: &Value) -> Value {
    if !id.is_null()
        && let Value::Object(o) = &mut reply
    {
        o.insert("id".into(), id.clone());
    }
    reply
}

/// Time limits of a connection (from `[socket]`).
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// A begun request line must end within this.
    pub line: Duration,
    /// A connection with no request for this long is closed.
    pub idle: Duration,
}

impl Limits {
    pub fn of(cfg: &super::config::SocketConfig) -> Self {
        Self {
            line: Duration::from_millis(cfg.line_timeout_ms.max(1)),
            idle: Duration::from_secs(cfg.idle_timeout_s.max(1)),
        }
    }
}

pub use super::refusal::too_many_connections;

/// Writes one refusal line (bounded in time: a client that does not read cannot hold it) and
/// closes.
pub async fn refuse<S: AsyncWrite + Unpin>(mut stream: S, msg: String) {
    let mut line = fail(msg).to_string();
    line.push('\n');
    let _ = tokio::time::timeout(Duration::from_secs(1), async {
        let _ = stream.write_all(line.as_bytes()).await;
        let _ = stream.shutdown().await;
    })
    .await;
}

/// Serves one connection until it closes, the client idles past `limits.idle`, or a begun line
/// is not finished within `limits.line`.
pub async fn serve<H, S>(shared: Arc<H>, peer: Peer, stream: S, limits: Limits)
where
    H: Handler,
    S: AsyncRead + AsyncWrite + Unpin,
{
    let (rd, mut wr) = tokio::io::split(stream);
    let codec = RequestLines(LinesCodec::new_with_max_length(MAX_LINE));
    let mut lines = FramedRead::new(rd, codec);
    // `idle` runs from the last request; once bytes of a line are buffered, `line` runs from when
    // they were first seen (checked every `tick`; cancelling `next()` keeps the buffer).
    let tick = (limits.line / 4).max(Duration::from_millis(5));
    let mut idle_from = tokio::time::Instant::now();
    let mut begun: Option<tokio::time::Instant> = None;
    loop {
        let now = tokio::time::Instant::now();
        if begun.is_none() && !lines.read_buffer().is_empty() {
            begun = Some(now);
        }
        let deadline = match begun {
            Some(t) => t + limits.line,
            None => idle_from + limits.idle,
        };
        if now >= deadline {
            let msg = match begun {
                Some(_) => format!(
                    "closing: request line not finished within {} ms",
                    limits.line.as_millis()
                ),
                None => format!("closing: no request for {} s", limits.idle.as_secs()),
            };
            let _ = write_line(&mut wr, &fail(msg)).await;
            return;
        }
        let wake = if begun.is_some() {
            deadline
        } else {
            deadline.min(now + tick)
        };
        let next = match tokio::time::timeout_at(wake, lines.next()).await {
            Err(_) => continue,
            Ok(None) => return,
            Ok(Some(next)) => next,
        };
        idle_from = tokio::time::Instant::now();
        begun = None;
        let line = match next {
            Ok(Line::Text(line)) => line,
            Ok(Line::NotUtf8) => {
                let reply = fail("malformed request: the line is not UTF-8");
                if write_line(&mut wr, &reply).await.is_err() {
                    return;
                }
                continue;
            }
            Err(LinesCodecError::MaxLineLengthExceeded) => {
                let msg = format!("request line longer than {MAX_LINE} bytes; closing");
                let _ = write_line(&mut wr, &fail(msg)).await;
                return;
            }
            Err(LinesCodecError::Io(_)) => return,
        };
        if line.trim().is_empty() {
            continue;
        }
        if is_http_request_line(&line) {
            let reply = shared.refuse_http(&peer, &line).await;
            let _ = write_line(&mut wr, &reply).await;
            return;
        }
        let Parsed { id, token, request } = parse_request(line.as_bytes());
        let reply = match request {
            Err(msg) => fail(msg),
            Ok(Request::Subscribe) => match shared.subscribe(&peer, token).await {
                Ok(rx) => {
                    let ok = with_id(Reply::ok("subscribed", Empty {}).to_value(), &id);
                    if write_line(&mut wr, &ok).await.is_err() {
                        return;
                    }
                    stream_events(rx, &mut wr).await;
                    return;
                }
                Err(refusal) => refusal,
            },
            Ok(r) => shared.handle(&peer, token, r).await,
        };
        if write_line(&mut wr, &with_id(reply, &id)).await.is_err() {
            return;
        }
    }
}

async fn write_line<W: AsyncWrite + Unpin>(w: &mut W, v: &Value) -> std::io::Result<()> {
    let mut bytes = serde_json::to_vec(v).map_err(std::io::Error::other)?;
    bytes.push(b'\n');
    w.write_all(&bytes).await?;
    w.flush().await
}

async fn stream_events<W: AsyncWrite + Unpin>(
    mut rx: tokio::sync::broadcast::Receiver<Arc<str>>,
    w: &mut W,
) {
    use tokio::sync::broadcast::error::RecvError;
    loop {
        let line = match rx.recv().await {
            Ok(l) => l,
            Err(RecvError::Lagged(n)) => {
                Arc::from(format!("{{\"event\":\"lagged\",\"missed\":{n}}}").as_str())
            }
            Err(RecvError::Closed) => return,
        };
        if w.write_all(line.as_bytes()).await.is_err() || w.write_all(b"\n").await.is_err() {
            return;
        }
        // Flush only when no more events are ready, so a busy stream batches its writes.
        if rx.is_empty() && w.flush().await.is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncBufReadExt, BufReader};

    /// Answers every request with its method's name.
    struct Echo;

    impl Handler for Echo {
        fn handle(
            &self,
            _peer: &Peer,
            _token: Option<String>,
            req: Request,
        ) -> impl std::future::Future<Output = Value> + Send {
            let name = serde_json::to_value(&req).unwrap_or(Value::Null)["method"].clone();
            async move { json!({"success": true, "msg": name}) }
        }
        async fn subscribe(
            &self,
            _peer: &Peer,
            _token: Option<String>,
        ) -> Result<tokio::sync::broadcast::Receiver<Arc<str>>, Value> {
            Ok(tokio::sync::broadcast::channel(1).1)
        }
        async fn refuse_http(&self, _peer: &Peer, _line: &str) -> Value {
            fail("http")
        }
    }

    fn tcp_peer() -> Peer {
        Peer::Tcp {
            addr: "127.0.0.1:9".parse().unwrap(),
        }
    }

    /// Over a real stream: an unknown field is refused by name and the connection stays
    /// usable; a line over MAX_LINE gets a clear error and closes the connection.
    #[tokio::test]
    async fn unknown_fields_and_oversize_lines_are_refused_over_the_stream() {
        let (client, server) = tokio::io::duplex(1 << 16);
        let limits = Limits {
            line: Duration::from_secs(5),
            idle: Duration::from_secs(60),
        };
        let task = tokio::spawn(serve(Arc::new(Echo), tcp_peer(), server, limits));
        let (rd, mut wr) = tokio::io::split(client);
        let mut rd = BufReader::new(rd);
        let mut reply = String::new();
        wr.write_all(b"{\"method\":\"status\",\"params\":{\"extra\":1},\"id\":4}\n")
            .await
            .unwrap();
        rd.read_line(&mut reply).await.unwrap();
        let v: Value = serde_json::from_str(&reply).unwrap();
        assert_eq!(
            (v["success"].clone(), v["id"].clone()),
            (json!(false), json!(4))
        );
        assert!(v["msg"].as_str().unwrap().contains("status"), "{v}");
        reply.clear();
        wr.write_all(b"\xff\xfe{}\n").await.unwrap();
        rd.read_line(&mut reply).await.unwrap();
        let v: Value = serde_json::from_str(&reply).unwrap();
        assert!(v["msg"].as_str().unwrap().contains("UTF-8"), "{v}");
        reply.clear();
        wr.write_all(b"{\"method\":\"queue_get\"}\n").await.unwrap();
        rd.read_line(&mut reply).await.unwrap();
        assert_eq!(
            serde_json::from_str::<Value>(&reply).unwrap()["msg"],
            "queue_get"
        );
        reply.clear();
        let long = vec![b'x'; MAX_LINE + 10];
        let writer = tokio::spawn(async move {
            let _ = wr.write_all(&long).await;
            let _ = wr.write_all(b"\n").await;
        });
        rd.read_line(&mut reply).await.unwrap();
        let v: Value = serde_json::from_str(&reply).unwrap();
        assert_eq!(v["success"], false);
        assert!(v["msg"].as_str().unwrap().contains("longer than"), "{v}");
        reply.clear();
        assert_eq!(
            rd.read_line(&mut reply).await.unwrap(),
            0,
            "closed: {reply}"
        );
        task.await.unwrap();
        writer.abort();
    }

    #[test]
    fn http_request_lines_are_recognised() {
        assert!(is_http_request_line("POST / HTTP/1.1"));
        assert!(is_http_request_line("GET /status HTTP/1.0"));
        assert!(!is_http_request_line(r#"{"method":"status"}"#));
        assert!(!is_http_request_line("GET without a version"));
    }

    #[test]
    fn requests_parse_and_garbage_is_an_error_not_a_panic() {
        let p = parse_request(br#"{"method":"status","id":7,"token":"shk_x"}"#);
        assert!(matches!(p.request, Ok(Request::Status)));
        assert_eq!(p.id, json!(7));
        assert_eq!(p.token.as_deref(), Some("shk_x"));
        let r =
            parse_request(br#"{"method":"queue_item_move","params":{"uid":"a","pos":2}}"#).request;
        assert!(matches!(r, Ok(Request::QueueItemMove { pos: 2, .. })));
        let r = parse_request(br#"{"method":"re_abort"}"#).request;
        assert!(matches!(r, Ok(Request::ReAbort { reason: None })), "{r:?}");
        assert!(
            parse_request(br#"{"method":"status","token":5}"#)
                .request
                .is_err()
        );
        for bad in [
            &b"not json"[..],
            b"[1,2]",
            b"{}",
            br#"{"method":"frobnicate"}"#,
            br#"{"method":"queue_item_move","params":{"uid":"a","pos":-1}}"#,
            br#"{"method":"status","params":{"extra":1}}"#,
            b"\xff\xfe",
        ] {
            let r = parse_request(bad).request;
            assert!(r.is_err(), "{:?} parsed", String::from_utf8_lossy(bad));
        }
    }
}
