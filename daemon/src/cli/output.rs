//! Printing results: JSON on stdout for machines, a short table for people.

use std::io::Write;

use serde::Serialize;

/// Prints `value` as one pretty JSON document on stdout. A reader that closed the pipe early
/// (`… --json | head`) ends the output quietly; any other write error is returned.
pub fn print_json<T: Serialize>(value: &T) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => Ok(r?),
    }
}
