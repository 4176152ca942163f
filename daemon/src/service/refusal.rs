//! Every refusal the daemon sends a client, worded in one place: the connection limits, the
//! credentials, the roles and the e-stop rule. Each is one sentence an operator reads as it is
//! (clauses joined by `;`, no line breaks, no runs of spaces); the tests below build every one
//! and check that, and that no `"refused` text is written anywhere else in the service.

use std::time::Duration;

/// A connection beyond `[socket] max_connections`.
pub fn too_many_connections(max: usize) -> String {
    format!(
        "refused: the daemon serves at most {max} connections at once ([socket] \
         max_connections); close one and retry; an e-stop needs none (`shaker estop` falls back \
         to `shaker estop --signal` by itself)"
    )
}

/// A request over TCP without a token.
pub fn no_token() -> String {
    "refused: no token: every request over TCP needs one of the daemon's tokens (`shaker token \
     show` as the daemon's user; the client sends it with --token-file FILE or $SHAKER_TOKEN)"
        .into()
}

/// The tokens file cannot be read (`why`: the file and the error).
pub fn tokens_unreadable(why: &str) -> String {
    format!("refused: the daemon cannot read its tokens ({why})")
}

/// A token that is none of the daemon's.
pub fn wrong_token() -> String {
    "refused: wrong token (not one of the daemon's; `shaker token show` prints the current one, \
     `shaker token rotate` may have replaced yours)"
        .into()
}

/// A unix peer whose credentials the kernel did not give.
pub fn peer_unknown() -> String {
    "refused: the peer's uid cannot be established".into()
}

/// A unix peer of another uid with no granted group.
pub fn peer_not_granted(uid: u32, own_uid: u32) -> String {
    format!(
        "refused: peer uid {uid} is not the daemon's uid {own_uid} and no group of it is \
         granted a role ([socket] groups)"
    )
}

/// A request that needs a role the caller lacks.
pub fn needs_role(what: &str, needed: &str, who: &str, via: &str, has: &str) -> String {
    format!("refused: `{what}` needs the {needed} role; {who} via {via} has {has}")
}

/// Fault injection on a backend other than the simulated one.
pub fn fault_injection_sim_only() -> String {
    "refused: fault injection only on the simulated backend ([backend] kind = \"sim\"), never on \
     instruments"
        .into()
}

/// A watcher's second e-stop within the cooldown.
pub fn estop_rate_limit(cooldown: Duration, who: &str, since: Duration) -> String {
    format!(
        "refused: e-stop rate limit: a watcher may e-stop once per {} s ([socket] \
         estop_cooldown_s); {who} e-stopped {:.0} s ago and the drive has stayed off since \
         unless an operator restarted it; an operator can e-stop at any time, and the rig's own \
         red button is always there",
        cooldown.as_secs(),
        since.as_secs_f64()
    )
}

/// An HTTP request on the line-JSON socket.
pub fn http() -> String {
    "refused: this is the shaker daemon's line-JSON API, not HTTP (a browser or a web page \
     cannot use it); closing"
        .into()
}

/// Why `msg` is not one clean sentence, if it is not.
#[cfg(test)]
fn unclean(msg: &str) -> Option<&'static str> {
    if msg.contains("  ") {
        Some("a run of spaces")
    } else if msg.chars().any(char::is_control) {
        Some("a control character (a line break?)")
    } else if msg.trim() != msg {
        Some("leading or trailing space")
    } else if msg.ends_with('.') || msg.contains(". ") {
        Some("more than one sentence")
    } else if !msg.starts_with("refused: ") {
        Some("does not start with `refused: `")
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn every_refusal() -> Vec<(&'static str, String)> {
        let s = Duration::from_secs;
        vec![
            ("too_many_connections", too_many_connections(16)),
            ("no_token", no_token()),
            (
                "tokens_unreadable",
                tokens_unreadable("/d/tokens: No such file or directory (os error 2)"),
            ),
            ("wrong_token", wrong_token()),
            ("peer_unknown", peer_unknown()),
            ("peer_not_granted", peer_not_granted(1001, 1000)),
            (
                "needs_role",
                needs_role(
                    "queue_start",
                    "operating",
                    "token viewer",
                    "tcp",
                    "watching",
                ),
            ),
            ("fault_injection_sim_only", fault_injection_sim_only()),
            (
                "estop_rate_limit",
                estop_rate_limit(s(600), "token viewer", s(12)),
            ),
            ("http", http()),
        ]
    }

    #[test]
    fn every_refusal_is_one_clean_sentence() {
        for (name, msg) in every_refusal() {
            assert_eq!(unclean(&msg), None, "{name}: {msg:?}");
        }
    }

    #[test]
    fn the_check_finds_what_it_looks_for() {
        // The TCP refusal as a string broken over lines without `\` read.
        let broken = "refused: no token: every request over TCP needs one of the daemon's tokens                  (`shaker token show`)";
        assert_eq!(unclean(broken), Some("a run of spaces"));
        assert_eq!(
            unclean("refused: a\nb"),
            Some("a control character (a line break?)")
        );
        assert_eq!(unclean("refused: one. Two"), Some("more than one sentence"));
        assert_eq!(
            unclean("no such run"),
            Some("does not start with `refused: `")
        );
    }

    /// Refusals are worded here only: no other file of the service writes one.
    #[test]
    fn no_other_service_file_words_a_refusal() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src/service");
        let mut stack = vec![dir];
        let mut elsewhere = Vec::new();
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else if p.extension().is_some_and(|x| x == "rs")
                    && !p.ends_with("service/refusal.rs")
                    && std::fs::read_to_string(&p).unwrap().contains("\"refused: ")
                {
                    elsewhere.push(p);
                }
            }
        }
        assert!(
            elsewhere.is_empty(),
            "refusals worded outside refusal.rs: {elsewhere:?}"
        );
    }
}
