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

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use super::api_types::Request;
pub use super::types::{AuditEntry, Role, Via};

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
            when_unix_s: super::types::unix_now_s(),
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

/// The role a request needs (`Request::Estop` has its own rule, see [`Gate::estop`]).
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

/// Constant-time equality of two byte strings: every byte of the longer one is read and folded
/// into one difference word, so the time does not depend on where (or whether) they differ. The
/// lengths are not secret (every token has the same length).
pub fn tokens_equal(a: &[u8], b: &[u8]) -> bool {
    tokens_equal_visiting(a, b, |_| {})
}

/// [`tokens_equal`], calling `visit(i)` for every index it reads (for the test that no byte is
/// skipped).
fn tokens_equal_visiting(a: &[u8], b: &[u8], mut visit: impl FnMut(usize)) -> bool {
    let n = a.len().max(b.len());
    let mut diff = a.len() ^ b.len();
    for i in 0..n {
        visit(i);
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0);
        diff |= usize::from(x ^ y);
    }
    // The compiler must not turn the fold into a search for the first difference.
    std::hint::black_box(diff) == 0
}

/// One API token: a name (what the audit says), a role and the secret.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Token {
    pub name: String,
    pub role: Role,
    pub secret: String,
}

/// Errors of the tokens file.
#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
}

fn file_err(path: &Path, message: impl Into<String>) -> TokenError {
    TokenError::File {
        path: path.to_owned(),
        message: message.into(),
    }
}

/// The tokens file of a data dir.
pub fn tokens_path(data_dir: &Path) -> PathBuf {
    data_dir.join("tokens")
}

/// The tokens made at first start.
const DEFAULT_TOKENS: [(&str, Role); 2] =
    [("operator", Role::Operating), ("viewer", Role::Watching)];

/// A new secret: `shk_` and 32 bytes from the kernel's random source, in hex.
pub fn new_secret() -> Result<String, std::io::Error> {
    use std::io::Read;
    let mut b = [0u8; 32];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut b)?;
    Ok(format!(
        "shk_{}",
        b.iter().map(|x| format!("{x:02x}")).collect::<String>()
    ))
}

/// Reads the tokens file: one token a line, `name role secret`; `#` starts a comment. The file
/// must be the daemon user's alone (no group or other permission bits), as ssh requires of its
/// keys.
pub fn read_tokens(path: &Path) -> Result<Vec<Token>, TokenError> {
    use std::os::unix::fs::PermissionsExt;
    let meta = std::fs::metadata(path).map_err(|e| file_err(path, e.to_string()))?;
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(file_err(
            path,
            format!("mode {mode:04o}: others may read the tokens; `chmod 600` it"),
        ));
    }
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e.to_string()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        let bad = |m: &str| file_err(path, format!("line {}: {m}", i + 1));
        let [name, role, secret] = f[..] else {
            return Err(bad("expected `name role secret`"));
        };
        let role = match role {
            "watching" => Role::Watching,
            "operating" => Role::Operating,
            r => return Err(bad(&format!("role `{r}`: expected watching or operating"))),
        };
        if secret.len() < 32 {
            return Err(bad("the secret is shorter than 32 characters"));
        }
        out.push(Token {
            name: name.into(),
            role,
            secret: secret.into(),
        });
    }
    Ok(out)
}

/// Writes the tokens file atomically (a 0600 file renamed over the old one).
pub fn write_tokens(path: &Path, tokens: &[Token]) -> Result<(), TokenError> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let tmp = path.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    let mut text = String::from(
        "# shaker API tokens: name role secret (`shaker token show|rotate`). Keep this file 0600.\n",
    );
    for t in tokens {
        text.push_str(&format!("{} {} {}\n", t.name, t.role.name(), t.secret));
    }
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|e| file_err(path, e.to_string()))
}

/// The tokens of the data dir, made (operator and viewer) if there are none yet.
pub fn ensure_tokens(data_dir: &Path) -> Result<Vec<Token>, TokenError> {
    let path = tokens_path(data_dir);
    if path.exists() {
        return read_tokens(&path);
    }
    let mut tokens = Vec::new();
    for (name, role) in DEFAULT_TOKENS {
        tokens.push(Token {
            name: name.into(),
            role,
            secret: new_secret().map_err(|e| file_err(&path, e.to_string()))?,
        });
    }
    write_tokens(&path, &tokens)?;
    Ok(tokens)
}

/// Replaces the secret of `name` (or of every token); creates the file if missing.
pub fn rotate_tokens(data_dir: &Path, name: Option<&str>) -> Result<Vec<Token>, TokenError> {
    let path = tokens_path(data_dir);
    let mut tokens = ensure_tokens(data_dir)?;
    if let Some(n) = name
        && !tokens.iter().any(|t| t.name == n)
    {
        return Err(file_err(&path, format!("no token named `{n}`")));
    }
    for t in tokens.iter_mut() {
        if name.is_none_or(|n| n == t.name) {
            t.secret = new_secret().map_err(|e| file_err(&path, e.to_string()))?;
        }
    }
    write_tokens(&path, &tokens)?;
    Ok(tokens)
}

/// The token a secret belongs to, compared in constant time against every token.
pub fn find_token<'a>(tokens: &'a [Token], secret: &str) -> Option<&'a Token> {
    let mut found = None;
    for t in tokens {
        // No early exit: every token is compared, whichever matches.
        if tokens_equal(t.secret.as_bytes(), secret.as_bytes()) {
            found = Some(t);
        }
    }
    found
}

/// The daemon's view of its tokens file: read again whenever the file changes (so `shaker token
/// rotate` takes effect at the next request, without a restart).
#[derive(Debug)]
pub struct TokenStore {
    path: PathBuf,
    cache: Mutex<Option<(FileStamp, TokensRead)>>,
}

/// What identifies a version of a file: inode, length, modification time.
type FileStamp = (u64, u64, Option<std::time::SystemTime>);
/// The tokens of one version of the file, or why it could not be used.
type TokensRead = Result<Vec<Token>, String>;

impl TokenStore {
    pub fn new(path: PathBuf) -> Self {
        Self {
            path,
            cache: Mutex::new(None),
        }
    }

    /// The current tokens, or why there are none.
    pub fn current(&self) -> Result<Vec<Token>, String> {
        use std::os::unix::fs::MetadataExt;
        let meta =
            std::fs::metadata(&self.path).map_err(|e| format!("{}: {e}", self.path.display()))?;
        let stamp = (meta.ino(), meta.len(), meta.modified().ok());
        let mut c = self.cache.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((s, tokens)) = c.as_ref()
            && *s == stamp
        {
            return tokens.clone();
        }
        let tokens = read_tokens(&self.path).map_err(|e| e.to_string());
        *c = Some((stamp, tokens.clone()));
        tokens
    }

    /// The caller a TCP request's token makes, or (who, why refused).
    pub fn caller(&self, token: Option<&str>, address: String) -> Result<Caller, (String, String)> {
        let Some(secret) = token else {
            return Err((
                "unknown".into(),
                "refused: no token: every request over TCP needs one of the daemon's tokens                  (`shaker token show` as the daemon's user; the client sends it with                  --token-file FILE or $SHAKER_TOKEN)"
                    .into(),
            ));
        };
        let tokens = self.current().map_err(|e| {
            (
                "unknown".into(),
                format!("refused: the daemon cannot read its tokens ({e})"),
            )
        })?;
        match find_token(&tokens, secret) {
            Some(t) => Ok(Caller {
                who: format!("token {}", t.name),
                via: Via::Tcp,
                address: Some(address),
                role: t.role,
            }),
            None => Err((
                "unknown".into(),
                "refused: wrong token (not one of the daemon's; `shaker token show` prints the                  current one, `shaker token rotate` may have replaced yours)"
                    .into(),
            )),
        }
    }
}

/// One line of `/etc/group`: name, gid, members.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GroupEntry {
    pub name: String,
    pub gid: u32,
    pub members: Vec<String>,
}

/// Parses `/etc/group`-format text.
pub fn parse_groups(text: &str) -> Vec<GroupEntry> {
    text.lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split(':').collect();
            let gid = f.get(2)?.parse().ok()?;
            Some(GroupEntry {
                name: f.first()?.to_string(),
                gid,
                members: f
                    .get(3)
                    .map(|m| {
                        m.split(',')
                            .filter(|s| !s.is_empty())
                            .map(str::to_owned)
                            .collect()
                    })
                    .unwrap_or_default(),
            })
        })
        .collect()
}

/// The user name of a uid in `/etc/passwd`-format text.
pub fn user_name(passwd: &str, uid: u32) -> Option<String> {
    passwd.lines().find_map(|l| {
        let f: Vec<&str> = l.split(':').collect();
        (f.get(2)?.parse::<u32>().ok()? == uid).then(|| f[0].to_string())
    })
}

/// `[socket] groups`: a group (by name, or by number) granted a role on the unix socket.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GroupGrant {
    pub group: String,
    pub gid: u32,
    pub role: Role,
}

/// Resolves `[socket] groups` against `/etc/group`-format text: a number is a gid as it is; a
/// name must exist.
pub fn resolve_grants(
    groups: &BTreeMap<String, Role>,
    group_file: &str,
) -> Result<Vec<GroupGrant>, String> {
    let entries = parse_groups(group_file);
    groups
        .iter()
        .map(|(g, role)| {
            let gid = match g.parse::<u32>() {
                Ok(n) => n,
                Err(_) => entries
                    .iter()
                    .find(|e| &e.name == g)
                    .map(|e| e.gid)
                    .ok_or_else(|| format!("group `{g}` is not in /etc/group"))?,
            };
            Ok(GroupGrant {
                group: g.clone(),
                gid,
                role: *role,
            })
        })
        .collect()
}

/// The role of a unix-socket peer: the daemon's own uid operates; otherwise the highest role a
/// granted group gives (the peer's primary gid, or a group whose `/etc/group` line lists the
/// peer's user). `Err` says why the peer is refused.
pub fn unix_peer_role(
    peer: Option<(u32, u32)>,
    own_uid: u32,
    grants: &[GroupGrant],
    group_file: &str,
    passwd: &str,
) -> Result<(Role, String), String> {
    let Some((uid, gid)) = peer else {
        return Err("refused: the peer's uid cannot be established".into());
    };
    if uid == own_uid {
        return Ok((Role::Operating, "the daemon's own uid".into()));
    }
    let user = user_name(passwd, uid);
    let entries = parse_groups(group_file);
    let member = |g: &GroupGrant| {
        g.gid == gid
            || user.as_ref().is_some_and(|u| {
                entries
                    .iter()
                    .any(|e| e.gid == g.gid && e.members.iter().any(|m| m == u))
            })
    };
    match grants.iter().filter(|g| member(g)).max_by_key(|g| g.role) {
        Some(g) => Ok((g.role, format!("group {} ({})", g.group, g.role.name()))),
        None => Err(format!(
            "refused: peer uid {uid} is not the daemon's uid {own_uid} and no group of it is \
             granted a role ([socket] groups)"
        )),
    }
}

/// How a unix peer is named in the audit: `uid 1000 (alice)`.
pub fn uid_name(uid: u32, passwd: &str) -> String {
    match user_name(passwd, uid) {
        Some(n) => format!("uid {uid} ({n})"),
        None => format!("uid {uid}"),
    }
}

/// Refusals counted per source; past a free burst, each further refusal's reply waits
/// (doubling from 100 ms to 5 s), so guessing and flooding are slow. A source with no refusal
/// for `WINDOW` starts afresh.
#[derive(Debug)]
pub struct Throttle {
    by_source: Mutex<HashMap<String, (Instant, u32)>>,
    /// Refusals answered at once (`[socket] refusal_burst`).
    free: u32,
}

impl Default for Throttle {
    fn default() -> Self {
        Self::new(Self::FREE)
    }
}

impl Throttle {
    /// Refusals answered at once, by default.
    pub const FREE: u32 = 5;
    pub const WINDOW: Duration = Duration::from_secs(60);
    pub const MAX_DELAY: Duration = Duration::from_secs(5);

    pub fn new(free: u32) -> Self {
        Self {
            by_source: Mutex::new(HashMap::new()),
            free,
        }
    }

    /// Counts a refusal of `source`; returns how long its reply waits.
    pub fn refused(&self, source: &str) -> Duration {
        let mut m = self.by_source.lock().unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        m.retain(|_, (t, _)| now.duration_since(*t) < Self::WINDOW);
        let e = m.entry(source.to_owned()).or_insert((now, 0));
        e.0 = now;
        e.1 += 1;
        delay_after(e.1, self.free)
    }
}

/// The wait before the reply to the `n`-th refusal in a row, the first `free` being at once.
pub fn delay_after(n: u32, free: u32) -> Duration {
    if n <= free {
        return Duration::ZERO;
    }
    let ms = 100u64 << (n - free - 1).min(6);
    Duration::from_millis(ms).min(Throttle::MAX_DELAY)
}

/// The e-stop rule's memory: when each watcher last e-stopped.
#[derive(Debug, Default)]
pub struct EstopRule {
    last_by_watcher: Mutex<HashMap<String, Instant>>,
}

impl EstopRule {
    /// Whether `caller` may e-stop now (and if so, remembers it). Operators always may; a
    /// watcher once per `cooldown`.
    pub fn allow(&self, caller: &Caller, cooldown: Duration) -> Result<(), String> {
        if caller.role == Role::Operating {
            return Ok(());
        }
        let mut m = self
            .last_by_watcher
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        if let Some(t) = m.get(&caller.who) {
            let since = now.duration_since(*t);
            if since < cooldown {
                return Err(format!(
                    "refused: e-stop rate limit: a watcher may e-stop once per {} s \
                     ([socket] estop_cooldown_s); {} e-stopped {:.0} s ago and the drive has \
                     stayed off since unless an operator restarted it; an operator can e-stop \
                     at any time, and the rig's own red button is always there",
                    cooldown.as_secs(),
                    caller.who,
                    since.as_secs_f64()
                ));
            }
        }
        m.insert(caller.who.clone(), now);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_compare_reads_every_byte_whatever_differs_first() {
        let secret = b"shk_0123456789abcdef0123456789abcdef";
        let n = secret.len();
        // Differing at the first byte, at the last, nowhere; shorter and longer inputs.
        let mut first = *secret;
        first[0] ^= 1;
        let mut last = *secret;
        last[n - 1] ^= 1;
        let cases: [(&[u8], bool); 5] = [
            (&first, false),
            (&last, false),
            (secret, true),
            (&secret[..3], false),
            (b"shk_0123456789abcdef0123456789abcdef-and-more", false),
        ];
        for (guess, equal) in cases {
            let mut seen = Vec::new();
            let r = tokens_equal_visiting(secret, guess, |i| seen.push(i));
            assert_eq!(r, equal, "{}", String::from_utf8_lossy(guess));
            let expect: Vec<usize> = (0..n.max(guess.len())).collect();
            assert_eq!(seen, expect, "every index read, in order, no early exit");
        }
        // Lengths that differ by a multiple of 256 are still different.
        assert!(!tokens_equal(&[0u8; 256], &[]));
        assert!(!tokens_equal(&[], &[0u8; 256]));
    }

    #[test]
    fn every_token_is_compared_and_the_right_one_found() {
        let tokens = vec![
            Token {
                name: "operator".into(),
                role: Role::Operating,
                secret: "a".repeat(40),
            },
            Token {
                name: "viewer".into(),
                role: Role::Watching,
                secret: "b".repeat(40),
            },
        ];
        assert_eq!(find_token(&tokens, &"b".repeat(40)).unwrap().name, "viewer");
        assert_eq!(
            find_token(&tokens, &"a".repeat(40)).unwrap().role,
            Role::Operating
        );
        assert!(find_token(&tokens, &"a".repeat(39)).is_none());
        assert!(find_token(&tokens, "").is_none());
    }

    #[test]
    fn the_tokens_file_is_made_0600_rotated_and_refused_when_others_may_read_it() {
        use std::os::unix::fs::PermissionsExt;
        let d = tempfile::tempdir().unwrap();
        let t = ensure_tokens(d.path()).unwrap();
        let p = tokens_path(d.path());
        assert_eq!(
            std::fs::metadata(&p).unwrap().permissions().mode() & 0o777,
            0o600
        );
        assert_eq!(
            t.iter()
                .map(|t| (t.name.as_str(), t.role))
                .collect::<Vec<_>>(),
            [("operator", Role::Operating), ("viewer", Role::Watching)]
        );
        assert!(t.iter().all(|t| t.secret.len() == 68));
        assert_ne!(t[0].secret, t[1].secret);
        // A second start keeps them.
        assert_eq!(ensure_tokens(d.path()).unwrap(), t);
        let r = rotate_tokens(d.path(), Some("viewer")).unwrap();
        assert_eq!(r[0], t[0]);
        assert_ne!(r[1].secret, t[1].secret);
        assert!(rotate_tokens(d.path(), Some("nobody")).is_err());
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o640)).unwrap();
        let e = read_tokens(&p).unwrap_err().to_string();
        assert!(e.contains("0640") && e.contains("chmod 600"), "{e}");
    }

    const GROUP: &str = "root:x:0:\nlab:x:1500:alice,bob\nshaker:x:1600:carol\n";
    const PASSWD: &str = "root:x:0:0::/root:/bin/sh\nalice:x:1001:1001::/h:/bin/sh\n\
                          carol:x:1003:1003::/h:/bin/sh\ndave:x:1004:1500::/h:/bin/sh\n";

    #[test]
    fn unix_peers_get_the_role_of_their_uid_or_a_granted_group() {
        let groups = BTreeMap::from([
            ("lab".to_string(), Role::Watching),
            ("shaker".to_string(), Role::Operating),
        ]);
        let g = resolve_grants(&groups, GROUP).unwrap();
        let role = |p| unix_peer_role(p, 1000, &g, GROUP, PASSWD).map(|r| r.0);
        assert_eq!(role(Some((1000, 1000))), Ok(Role::Operating));
        // alice is listed in lab; carol in shaker; dave's primary group is lab.
        assert_eq!(role(Some((1001, 1001))), Ok(Role::Watching));
        assert_eq!(role(Some((1003, 1003))), Ok(Role::Operating));
        assert_eq!(role(Some((1004, 1500))), Ok(Role::Watching));
        let e = role(Some((0, 0))).unwrap_err();
        assert!(e.contains("uid 0") && e.contains("[socket] groups"), "{e}");
        assert!(role(Some((1002, 1002))).is_err());
        assert!(role(None).is_err());
        // Without grants, only the daemon's uid.
        assert!(unix_peer_role(Some((1001, 1500)), 1000, &[], GROUP, PASSWD).is_err());
        let missing = BTreeMap::from([("nosuch".to_string(), Role::Watching)]);
        assert!(
            resolve_grants(&missing, GROUP)
                .unwrap_err()
                .contains("nosuch")
        );
        let by_number = BTreeMap::from([("4242".to_string(), Role::Watching)]);
        assert_eq!(resolve_grants(&by_number, GROUP).unwrap()[0].gid, 4242);
    }

    #[test]
    fn refusals_past_the_burst_wait_longer_up_to_the_cap() {
        let d: Vec<u64> = (1..=14)
            .map(|n| delay_after(n, Throttle::FREE).as_millis() as u64)
            .collect();
        assert_eq!(
            d,
            [
                0, 0, 0, 0, 0, 100, 200, 400, 800, 1600, 3200, 5000, 5000, 5000
            ]
        );
        let t = Throttle::default();
        for _ in 0..Throttle::FREE {
            assert_eq!(t.refused("tcp 127.0.0.1"), Duration::ZERO);
        }
        assert!(t.refused("tcp 127.0.0.1") > Duration::ZERO);
        // Another source has its own count.
        assert_eq!(t.refused("uid 1001"), Duration::ZERO);
    }

    #[test]
    fn a_watcher_may_e_stop_once_per_cooldown_an_operator_always() {
        let rule = EstopRule::default();
        let watcher = Caller {
            who: "token viewer".into(),
            via: Via::Tcp,
            address: None,
            role: Role::Watching,
        };
        let operator = Caller {
            who: "token operator".into(),
            role: Role::Operating,
            ..watcher.clone()
        };
        let cool = Duration::from_secs(600);
        assert!(rule.allow(&watcher, cool).is_ok());
        let e = rule.allow(&watcher, cool).unwrap_err();
        assert!(e.contains("once per 600 s"), "{e}");
        for _ in 0..3 {
            assert!(rule.allow(&operator, cool).is_ok());
        }
        // After the cooldown the watcher may again.
        assert!(rule.allow(&watcher, Duration::ZERO).is_ok());
    }

    #[test]
    fn every_request_has_a_role_and_only_watching_ones_leave_state_alone() {
        assert_eq!(needed_role(&Request::Status), Role::Watching);
        assert_eq!(needed_role(&Request::QueueStart), Role::Operating);
        assert!(changes_state(&Request::Estop));
        assert!(!changes_state(&Request::Subscribe));
        assert_eq!(method_name(&Request::ReAbort { reason: None }), "re_abort");
    }
}
