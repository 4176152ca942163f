//! Who may move the plate: the credential of every way in, the role it grants, and the e-stop
//! rule (docs/security.md).
//!
//! - **Unix socket**: the kernel's peer credentials (`SO_PEERCRED`). The daemon's own uid
//!   operates; a peer whose group (its primary gid, or a group listing its user in
//!   `/etc/group`) is granted a role by `[socket] groups` has that role; anyone else is refused
//!   at connect.
//! - **TCP** (loopback only): no peer credentials, so every request carries a token
//!   (`"token"` beside `"method"`). The daemon creates its tokens at first start in
//!   `<data_dir>/tokens` (mode 0600): `operator` (operating) and `viewer` (watching);
//!   `shaker token show|rotate` reads and replaces them. No token, no command.
//! - **Roles**: watching (status, queue, history, watch, the audit) and operating (submit,
//!   start, stop, pause, resume, abort, remove, move; fault injection where the backend is
//!   simulated).
//! - **E-stop**: anyone with a role may e-stop. An operator always can; a watcher once per
//!   `[socket] estop_cooldown_s` (the first one leaves the drive off and the queue stopped, so a
//!   second one from the same watcher could only stop the run an operator restarted). The
//!   daemon's own user also has `shaker estop --signal`, which no rule limits.
//!
//! Tokens are compared in constant time ([`tokens_equal`]: every byte of the longer input is
//! read, whatever differs first), against every token of the file (no early exit on a match).
//!
//! The files, by what each decides: [`unix_peers`] (the role of a unix-socket peer), [`tokens`]
//! (the caller a TCP token makes), [`caller`] (who a connection and a request are),
//! [`roles`] (the role a request needs), [`estop_rule`] (whether a caller may e-stop now),
//! [`throttle`] (how long a refused source waits). The words of every refusal are
//! [`super::refusal`]'s; the rest of the e-stop is [`super::estop`].

mod caller;
mod estop_rule;
mod roles;
mod throttle;
mod tokens;
mod unix_peers;

pub use caller::{Caller, Peer};
pub use estop_rule::EstopRule;

pub use roles::{changes_state, method_name, needed_role};
pub use throttle::{Throttle, delay_after};
pub use tokens::{
    Token, TokenError, TokenStore, ensure_tokens, find_token, new_secret, read_tokens,
    rotate_tokens, tokens_equal, tokens_path, write_tokens,
};
pub use unix_peers::{
    GroupEntry, GroupGrant, parse_groups, resolve_grants, uid_name, unix_peer_role, user_name,
};

pub use super::types::{AuditEntry, Role, Via};
