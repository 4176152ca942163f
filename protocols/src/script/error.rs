//! A script's errors: what kind, what, and where (`file:line:col`).

use rhai::{EvalAltResult, ParseError, Position};
use serde::{Deserialize, Serialize};

use super::config::ScriptConfig;

/// What kind of problem stopped a script.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScriptErrorKind {
    Syntax,
    /// A step outside the shaker's limits.
    Limit,
    /// Operations, steps, time, memory or call depth exhausted.
    Budget,
    /// Something the sandbox does not allow (modules, files).
    Sandbox,
    Runtime,
    /// The rig refused or faulted, or the run was aborted.
    Backend,
}

/// A refused or failed script, with where in it.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize, Deserialize)]
pub struct ScriptError {
    pub kind: ScriptErrorKind,
    pub message: String,
    pub script: String,
    pub line: Option<usize>,
    pub column: Option<usize>,
    /// The dry-run scenario under which it happened (none: the real run, or compilation).
    pub scenario: Option<String>,
}

impl std::fmt::Display for ScriptError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.script)?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
            if let Some(c) = self.column {
                write!(f, ":{c}")?;
            }
        }
        let kind = match self.kind {
            ScriptErrorKind::Syntax => "syntax error",
            ScriptErrorKind::Limit => "outside the shaker's limits",
            ScriptErrorKind::Budget => "over budget",
            ScriptErrorKind::Sandbox => "not allowed in scripts",
            ScriptErrorKind::Runtime => "error",
            ScriptErrorKind::Backend => "rig",
        };
        write!(f, ": {kind}: {}", self.message)?;
        match &self.scenario {
            Some(s) => write!(f, " (dry run, {s}; nothing was moved)"),
            None => Ok(()),
        }
    }
}

impl ScriptError {
    pub(crate) fn at(kind: ScriptErrorKind, message: String, script: &str, pos: Position) -> Self {
        ScriptError {
            kind,
            message,
            script: script.to_string(),
            line: pos.line(),
            column: pos.position(),
            scenario: None,
        }
    }

    pub(super) fn from_parse(e: &ParseError, script: &str) -> Self {
        let mut message = e.err_type().to_string();
        // `import`, `export` and `eval` are disabled keywords in the sandboxed engine.
        let sandboxed = ["import", "export", "eval"];
        let kind = if message.contains("is disabled")
            || matches!(e.err_type(), rhai::ParseErrorType::Reserved(k) if sandboxed.contains(&k.as_str()))
        {
            ScriptErrorKind::Sandbox
        } else {
            ScriptErrorKind::Syntax
        };
        if kind == ScriptErrorKind::Sandbox {
            message.push_str(" (scripts cannot import modules or eval code)");
        }
        ScriptError::at(kind, message, script, e.position())
    }

    pub(super) fn from_eval(e: &EvalAltResult, script: &str, cfg: &ScriptConfig) -> Self {
        use EvalAltResult as E;
        let b = &cfg.budget;
        let (kind, message) = match e {
            E::ErrorInFunctionCall(name, _, inner, pos) => {
                let mut err = ScriptError::from_eval(inner, script, cfg);
                let line = pos
                    .line()
                    .map_or(String::new(), |l| format!(" at line {l}"));
                err.message = format!("{} (in `{name}` called{line})", err.message);
                return err;
            }
            E::ErrorParsing(t, pos) => {
                return ScriptError::at(ScriptErrorKind::Syntax, t.to_string(), script, *pos);
            }
            E::ErrorTooManyOperations(_) => (
                ScriptErrorKind::Budget,
                format!(
                    "more than {} operations: an unbounded loop?",
                    b.max_operations
                ),
            ),
            E::ErrorDataTooLarge(what, _) => (
                ScriptErrorKind::Budget,
                format!(
                    "{what} over the memory limit ({} elements per array, {} per map, {} bytes per string)",
                    b.max_array_len, b.max_map_len, b.max_string_bytes
                ),
            ),
            E::ErrorStackOverflow(_) => (
                ScriptErrorKind::Budget,
                format!("calls nested deeper than {} levels", b.max_call_levels),
            ),
            E::ErrorTooManyVariables(_) => (
                ScriptErrorKind::Budget,
                format!("more than {} variables", b.max_variables),
            ),
            E::ErrorTooManyModules(_) | E::ErrorModuleNotFound(..) => (
                ScriptErrorKind::Sandbox,
                "scripts cannot load modules (no file access)".into(),
            ),
            E::ErrorFunctionNotFound(sig, _) => (
                ScriptErrorKind::Runtime,
                format!(
                    "no function {sig} (scripts have only the step functions and pure \
                     maths, strings, arrays and maps: no file, network or process access)"
                ),
            ),
            E::ErrorTerminated(v, _) => (ScriptErrorKind::Budget, v.to_string()),
            E::ErrorRuntime(v, _) => (ScriptErrorKind::Runtime, v.to_string()),
            other => {
                let s = other.to_string();
                // Rhai appends " (line L, position C)"; we report those separately.
                let s = s.rfind(" (line ").map_or(s.clone(), |i| s[..i].to_string());
                (ScriptErrorKind::Runtime, s)
            }
        };
        ScriptError::at(kind, message, script, e.position())
    }
}
