//! The TCP credential: the daemon's tokens file (`name role secret` a line, mode 0600, made at
//! first start, replaced by `shaker token rotate`), the constant-time compare, and the caller a
//! request's token makes.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use super::caller::Caller;
use crate::service::types::{Role, Via};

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
            return Err(("unknown".into(), crate::service::refusal::no_token()));
        };
        let tokens = self.current().map_err(|e| {
            (
                "unknown".into(),
                crate::service::refusal::tokens_unreadable(&e),
            )
        })?;
        match find_token(&tokens, secret) {
            Some(t) => Ok(Caller {
                who: format!("token {}", t.name),
                via: Via::Tcp,
                address: Some(address),
                role: t.role,
            }),
            None => Err(("unknown".into(), crate::service::refusal::wrong_token())),
        }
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
}
