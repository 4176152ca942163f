//! What each request needs: the role (watching or operating) and whether it changes the
//! daemon's state (so that it is audited when accepted).

use crate::service::api_types::Request;
use crate::service::types::Role;

/// The role a request needs (`Request::Estop` also has its own rule, [`super::EstopRule`]).
pub fn needed_role(req: &Request) -> Role {
    match req {
        Request::Status
        | Request::QueueGet
        | Request::HistoryGet
        | Request::AuditGet
        | Request::Subscribe
        | Request::Estop => Role::Watching,
        Request::QueueItemAdd { .. }
        | Request::QueueItemRemove { .. }
        | Request::QueueItemMove { .. }
        | Request::QueueStart
        | Request::QueueStop
        | Request::RePause
        | Request::ReResume
        | Request::ReAbort { .. }
        | Request::InjectFault { .. } => Role::Operating,
    }
}

/// Whether a request changes the daemon's state (audited when accepted; every refusal is).
pub fn changes_state(req: &Request) -> bool {
    needed_role(req) == Role::Operating || matches!(req, Request::Estop)
}

/// The method name of a request, as on the wire.
pub fn method_name(req: &Request) -> String {
    serde_json::to_value(req)
        .ok()
        .and_then(|v| v.get("method").and_then(|m| m.as_str()).map(str::to_owned))
        .unwrap_or_else(|| "?".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_request_has_a_role_and_only_watching_ones_leave_state_alone() {
        assert_eq!(needed_role(&Request::Status), Role::Watching);
        assert_eq!(needed_role(&Request::QueueStart), Role::Operating);
        assert!(changes_state(&Request::Estop));
        assert!(!changes_state(&Request::Subscribe));
        assert_eq!(method_name(&Request::ReAbort { reason: None }), "re_abort");
    }
}
