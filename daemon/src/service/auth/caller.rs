//! Who is asking: a connection as the accept loop knows it ([`Peer`]) and, once its
//! credential is checked, the caller of a request ([`Caller`]).

use crate::service::types::{AuditEntry, Role, Via, unix_now_s};

/// A connection as the accept loop knows it.
#[derive(Debug, Clone)]
pub enum Peer {
    /// A unix-socket peer: its uid and role (from its uid or a granted group).
    Unix {
        uid: u32,
        gid: u32,
        role: Role,
        why: String,
    },
    /// A loopback TCP peer: its address.
    Tcp { addr: std::net::SocketAddr },
}

impl Peer {
    pub fn via(&self) -> Via {
        match self {
            Peer::Unix { .. } => Via::Unix,
            Peer::Tcp { .. } => Via::Tcp,
        }
    }
    /// The key refusals are counted under (one person or one address, across connections).
    pub fn source_key(&self) -> String {
        match self {
            Peer::Unix { uid, .. } => format!("uid {uid}"),
            Peer::Tcp { addr } => format!("tcp {}", addr.ip()),
        }
    }
    /// Where from, for the audit: `None` on the unix socket, the address on TCP.
    pub fn address(&self) -> Option<String> {
        match self {
            Peer::Unix { .. } => None,
            Peer::Tcp { addr } => Some(addr.to_string()),
        }
    }
}

/// Who is asking, once their credential is checked.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// `uid 1000 (alice)` on the unix socket, `token operator` on TCP.
    pub who: String,
    pub via: Via,
    pub address: Option<String>,
    pub role: Role,
}

impl Caller {
    /// An audit entry for this caller's request.
    pub fn audit_entry(&self, what: String, accepted: bool, msg: String) -> AuditEntry {
        AuditEntry {
            when_unix_s: unix_now_s(),
            who: self.who.clone(),
            via: self.via,
            address: self.address.clone(),
            role: Some(self.role),
            what,
            detail: None,
            accepted,
            msg,
            run: None,
        }
    }
}
