//! The live view: while a run goes, every message written to its recording is also served to
//! Foxglove's app over the Foxglove WebSocket protocol (the Foxglove SDK's server), on the same
//! topics, with the same schemas and the same bytes, so one layout (`examples/foxglove-layout.json`)
//! shows the live run and the recorded file alike.
//!
//! Read-only: the server advertises no services, parameters or client publishing, so a viewer
//! can watch but never command. It listens on loopback only (`[live_view] listen`); the protocol
//! carries no credential, so exposing it beyond the machine is refused by the configuration.

use std::sync::Arc;

use foxglove::websocket::Capability;
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer};

use super::topics::{TOPICS, schema};

/// Why the live view did not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveViewError {
    #[error("live_view.listen `{addr}`: {message}")]
    Listen { addr: String, message: String },
    #[error("live view channel {topic}: {message}")]
    Channel { topic: String, message: String },
}

/// The running server and one channel per recorded topic (in [`TOPICS`] order).
pub struct LiveView {
    channels: Vec<Arc<RawChannel>>,
    server: foxglove::WebSocketServerHandle,
    ip: std::net::IpAddr,
    /// Kept so the channels stay registered with this server only.
    _context: Arc<Context>,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("url", &self.url())
            .finish()
    }
}

impl LiveView {
    /// Binds `addr` ("127.0.0.1:8765"; port 0 picks a free one) and registers the recording's
    /// channels.
    pub async fn start(addr: &str) -> Result<Self, LiveViewError> {
        let listen_err = |message: String| LiveViewError::Listen {
            addr: addr.to_string(),
            message,
        };
        let sa: std::net::SocketAddr = addr.parse().map_err(|e| listen_err(format!("{e}")))?;
        let context = Context::new();
        let mut channels = Vec::with_capacity(TOPICS.len());
        for (topic, schema_name) in TOPICS {
            let (schema_encoding, data, message_encoding) = schema(schema_name);
            let ch = context
                .channel_builder(topic)
                .schema(Schema::new(schema_name, schema_encoding, data))
                .message_encoding(message_encoding)
                .build_raw()
                .map_err(|e| LiveViewError::Channel {
                    topic: topic.to_string(),
                    message: e.to_string(),
                })?;
            channels.push(ch);
        }
        let server = WebSocketServer::new()
            .name(format!("shaker {}", env!("CARGO_PKG_VERSION")))
            .bind(sa.ip().to_string(), sa.port())
            .context(&context)
            // Time only: no client publishing, parameters or services (read-only).
            .capabilities([Capability::Time])
            .start()
            .await
            .map_err(|e| listen_err(e.to_string()))?;
        Ok(Self {
            channels,
            server,
            ip: sa.ip(),
            _context: context,
        })
    }

    /// The address viewers connect to, `ws://IP:PORT`.
    pub fn url(&self) -> String {
        format!(
            "ws://{}",
            std::net::SocketAddr::new(self.ip, self.server.port())
        )
    }

    /// Serves one recorded message (topic index into [`TOPICS`], log time, encoded bytes) to the
    /// connected viewers, and moves their clock to it. Costs nothing when no viewer subscribes.
    pub fn publish(&self, topic: usize, log_ns: u64, bytes: &[u8]) {
        if let Some(ch) = self.channels.get(topic)
            && ch.has_sinks()
        {
            ch.log_with_meta(bytes, PartialMetadata::with_log_time(log_ns));
            self.server.broadcast_time(log_ns);
        }
    }
}
