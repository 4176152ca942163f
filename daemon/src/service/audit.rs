//! The audit trail ([`AuditEntry`]): every state-changing request, accepted or refused, and every refusal of any
//! request or connection, with who, from where, what and when. Each entry goes to the journal
//! (fsynced, replayed at start: `shaker history --audit`), to the running run's recording
//! (`/audit`), and to the daemon's log when refused.

use super::journal::Record;
use super::shared::Shared;
use super::sink::{RecItem, RecMsg};
use super::types::{AUDIT_KEPT, AuditEntry};

impl Shared {
    /// Audits one entry: journal, memory, the running run's recording, and the log if refused.
    pub(super) fn audit(&self, mut e: AuditEntry) {
        e.run = self.state().running.as_ref().map(|r| r.uid.clone());
        if !e.accepted {
            tracing::warn!(
                "audit: refused {} from {} via {}: {}",
                e.what,
                e.who,
                e.via.name(),
                e.msg
            );
        }
        if e.run.is_some() {
            // The recorder writes it into the open recording (none between runs); sent before
            // the journal's fsync, so an e-stop's entry lands in the run it ends.
            let _ = self.recorder.send(RecMsg::Item(RecItem::Audit(e.clone())));
        }
        if let Err(err) = self.journal(&Record::Audit { entry: e.clone() }) {
            tracing::error!("audit entry not journaled: {err}");
        }
        let mut s = self.state();
        s.audit.push(e);
        if s.audit.len() > AUDIT_KEPT {
            let extra = s.audit.len() - AUDIT_KEPT;
            s.audit.drain(..extra);
        }
    }
}
