//! Pure parsers for instrument replies.
//!
//! Every reply that comes over a serial line goes through one of these functions before the
//! driver believes it. They take raw bytes (a line without its terminator, but possibly with stray
//! CR/LF, spaces or line noise), never panic, and return a [`ParseError`] saying what was wrong.
//! They are fuzzed with arbitrary bytes in the tests below.

use std::fmt;

/// Why a reply was not accepted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    #[error("reply is not printable ASCII")]
    NotAscii,
    #[error("empty reply")]
    Empty,
    #[error("not a number: {0:?}")]
    NotANumber(String),
    #[error("number is not finite: {0:?}")]
    NotFinite(String),
    #[error("expected {expected} comma-separated fields, got {got}")]
    FieldCount { expected: usize, got: usize },
    #[error("unexpected reply: {0:?}")]
    Unexpected(String),
}

/// Returns the reply as trimmed printable ASCII (spaces, CR, LF and NUL stripped at both ends).
pub fn ascii_line(bytes: &[u8]) -> Result<&str, ParseError> {
    let is_pad = |b: &u8| matches!(b, b' ' | b'\r' | b'\n' | b'\t' | 0);
    let start = bytes.iter().position(|b| !is_pad(b)).unwrap_or(bytes.len());
    let end = bytes
        .iter()
        .rposition(|b| !is_pad(b))
        .map_or(start, |i| i + 1);
    let body = &bytes[start..end];
    if body.is_empty() {
        return Err(ParseError::Empty);
    }
    if !body.iter().all(|b| (0x20..0x7f).contains(b)) {
        return Err(ParseError::NotAscii);
    }
    // All bytes are ASCII, so this cannot fail; map the impossible error anyway (no panics).
    std::str::from_utf8(body).map_err(|_| ParseError::NotAscii)
}

/// Parses one finite decimal number as the SR830 and SCPI instruments print them
/// (`80.000`, `+8.000000000000000E+01`, `-1.2e-3`). Rejects `inf`, `nan` and hex.
pub fn parse_number(text: &str) -> Result<f64, ParseError> {
    let t = text.trim();
    if t.is_empty() {
        return Err(ParseError::Empty);
    }
    // Rust's float parser also accepts "inf", "NaN" and "infinity": only digits, sign, point and
    // exponent are valid on these instruments.
    if !t
        .bytes()
        .all(|b| b.is_ascii_digit() || matches!(b, b'+' | b'-' | b'.' | b'e' | b'E'))
    {
        return Err(ParseError::NotANumber(t.to_string()));
    }
    let v: f64 = t
        .parse()
        .map_err(|_| ParseError::NotANumber(t.to_string()))?;
    if !v.is_finite() {
        return Err(ParseError::NotFinite(t.to_string()));
    }
    Ok(v)
}

/// A reply holding one number.
pub fn parse_f64_reply(bytes: &[u8]) -> Result<f64, ParseError> {
    parse_number(ascii_line(bytes)?)
}

/// A reply holding one integer (status bytes, indices, counters). Accepts `+3`, `3`, and a
/// float with an integral value such as `3.0` (some firmware prints indices that way).
pub fn parse_int_reply(bytes: &[u8]) -> Result<i64, ParseError> {
    let t = ascii_line(bytes)?;
    if let Ok(i) = t.parse::<i64>() {
        return Ok(i);
    }
    let v = parse_number(t)?;
    if v.fract() != 0.0 || v.abs() > 9.0e15 {
        return Err(ParseError::NotANumber(t.to_string()));
    }
    Ok(v as i64)
}

/// A reply holding exactly `n` comma-separated numbers (`SNAP?`).
pub fn parse_f64_list(bytes: &[u8], n: usize) -> Result<Vec<f64>, ParseError> {
    let t = ascii_line(bytes)?;
    let fields: Vec<&str> = t.split(',').collect();
    if fields.len() != n {
        return Err(ParseError::FieldCount {
            expected: n,
            got: fields.len(),
        });
    }
    fields.into_iter().map(parse_number).collect()
}

/// The four fields of an IEEE 488.2 `*IDN?` reply.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Identity {
    pub manufacturer: String,
    pub model: String,
    pub serial: String,
    pub firmware: String,
}

impl fmt::Display for Identity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{},{},{},{}",
            self.manufacturer, self.model, self.serial, self.firmware
        )
    }
}

/// Parses `*IDN?` (`Stanford_Research_Systems,SR830,s/n12345,ver1.07`).
pub fn parse_idn(bytes: &[u8]) -> Result<Identity, ParseError> {
    let t = ascii_line(bytes)?;
    let f: Vec<&str> = t.split(',').map(str::trim).collect();
    if f.len() != 4 {
        return Err(ParseError::FieldCount {
            expected: 4,
            got: f.len(),
        });
    }
    if f[0].is_empty() || f[1].is_empty() {
        return Err(ParseError::Unexpected(t.to_string()));
    }
    Ok(Identity {
        manufacturer: f[0].to_string(),
        model: f[1].to_string(),
        serial: f[2].to_string(),
        firmware: f[3].to_string(),
    })
}

/// One entry of a SCPI error queue (`SYST:ERR?` → `-222,"Data out of range"`); code 0 means
/// the queue is empty.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScpiError {
    pub code: i32,
    pub message: String,
}

/// Parses a `SYST:ERR?` reply.
pub fn parse_scpi_error(bytes: &[u8]) -> Result<ScpiError, ParseError> {
    let t = ascii_line(bytes)?;
    let (code, rest) = t
        .split_once(',')
        .ok_or_else(|| ParseError::Unexpected(t.to_string()))?;
    let code: i32 = code
        .trim()
        .parse()
        .map_err(|_| ParseError::NotANumber(code.to_string()))?;
    let rest = rest.trim();
    let message = rest
        .strip_prefix('"')
        .and_then(|r| r.strip_suffix('"'))
        .ok_or_else(|| ParseError::Unexpected(t.to_string()))?;
    if !(-800..=999).contains(&code) {
        return Err(ParseError::Unexpected(t.to_string()));
    }
    Ok(ScpiError {
        code,
        message: message.to_string(),
    })
}

/// A reply of the serial perturber (see [`super::perturber`] for the protocol).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PerturberReply {
    /// `OK <n>`: accepted; `n` is the kick counter after the command.
    Ok(u64),
    /// `ERR <code> <text>`.
    Err { code: u32, text: String },
    /// `READY`
    Ready,
    /// `BUSY`
    Busy,
    /// `FAULT <text>`
    Fault(String),
}

/// Parses one perturber reply line.
pub fn parse_perturber_reply(bytes: &[u8]) -> Result<PerturberReply, ParseError> {
    let t = ascii_line(bytes)?;
    let (word, rest) = match t.split_once(' ') {
        Some((w, r)) => (w, r.trim()),
        None => (t, ""),
    };
    match word {
        "OK" => rest
            .parse::<u64>()
            .map(PerturberReply::Ok)
            .map_err(|_| ParseError::NotANumber(rest.to_string())),
        "ERR" => {
            let (code, text) = rest.split_once(' ').unwrap_or((rest, ""));
            let code = code
                .parse::<u32>()
                .map_err(|_| ParseError::NotANumber(code.to_string()))?;
            Ok(PerturberReply::Err {
                code,
                text: text.trim().to_string(),
            })
        }
        "READY" if rest.is_empty() => Ok(PerturberReply::Ready),
        "BUSY" if rest.is_empty() => Ok(PerturberReply::Busy),
        "FAULT" => Ok(PerturberReply::Fault(rest.to_string())),
        _ => Err(ParseError::Unexpected(t.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn numbers_as_instruments_print_them() {
        assert_eq!(parse_f64_reply(b"80.000\r").unwrap(), 80.0);
        assert_eq!(parse_f64_reply(b"+8.000000000000000E+01\n").unwrap(), 80.0);
        assert_eq!(parse_f64_reply(b" -1.5e-3 ").unwrap(), -1.5e-3);
        assert!(parse_f64_reply(b"inf").is_err());
        assert!(parse_f64_reply(b"NaN").is_err());
        assert!(parse_f64_reply(b"1e999").is_err());
        assert!(parse_f64_reply(b"").is_err());
        assert!(parse_f64_reply(b"8\xff0").is_err());
        assert_eq!(parse_int_reply(b"+3").unwrap(), 3);
        assert_eq!(parse_int_reply(b"3.0").unwrap(), 3);
        assert!(parse_int_reply(b"3.5").is_err());
    }

    #[test]
    fn lists_idn_scpi_errors_and_perturber_replies() {
        assert_eq!(parse_f64_list(b"1.0,2.5e-3", 2).unwrap(), vec![1.0, 2.5e-3]);
        assert!(parse_f64_list(b"1.0,2.5e-3", 3).is_err());
        let id = parse_idn(b"Stanford_Research_Systems,SR830,s/n12345,ver1.07\r").unwrap();
        assert_eq!(id.model, "SR830");
        assert!(parse_idn(b"SR830").is_err());
        assert_eq!(
            parse_scpi_error(b"-222,\"Data out of range\"").unwrap(),
            ScpiError {
                code: -222,
                message: "Data out of range".into()
            }
        );
        assert_eq!(parse_scpi_error(b"+0,\"No error\"").unwrap().code, 0);
        assert!(parse_scpi_error(b"-222,Data out of range").is_err());
        assert_eq!(
            parse_perturber_reply(b"OK 7").unwrap(),
            PerturberReply::Ok(7)
        );
        assert_eq!(
            parse_perturber_reply(b"ERR 3 interlock open").unwrap(),
            PerturberReply::Err {
                code: 3,
                text: "interlock open".into()
            }
        );
        assert_eq!(
            parse_perturber_reply(b"READY").unwrap(),
            PerturberReply::Ready
        );
        assert!(parse_perturber_reply(b"OK").is_err());
        assert!(parse_perturber_reply(b"READYX").is_err());
    }

    proptest! {
        // Fuzzing: arbitrary bytes never make a parser panic, and whatever they accept is sane.
        #[test]
        fn parsers_never_panic_on_arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..64)) {
            if let Ok(v) = parse_f64_reply(&bytes) { prop_assert!(v.is_finite()); }
            let _ = parse_int_reply(&bytes);
            for n in 1..5 {
                if let Ok(v) = parse_f64_list(&bytes, n) {
                    prop_assert_eq!(v.len(), n);
                    prop_assert!(v.iter().all(|x| x.is_finite()));
                }
            }
            let _ = parse_idn(&bytes);
            let _ = parse_scpi_error(&bytes);
            let _ = parse_perturber_reply(&bytes);
        }

        // Same, for bytes that look almost right: valid replies with one byte replaced, dropped or
        // inserted (what line noise does).
        #[test]
        fn parsers_never_panic_on_corrupted_replies(
            which in 0usize..6, pos in 0usize..40, byte in any::<u8>(), op in 0u8..3
        ) {
            let good: [&[u8]; 6] = [
                b"+8.000000000000000E+01", b"1.234e-3,5.678e-4,1.2e-3,-45.0",
                b"Agilent Technologies,33220A,MY1234,2.02", b"-222,\"Data out of range\"",
                b"OK 12", b"ERR 3 interlock open",
            ];
            let mut v = good[which].to_vec();
            let p = pos.min(v.len().saturating_sub(1));
            match op { 0 => v[p] = byte, 1 => { v.remove(p); }, _ => v.insert(p, byte) }
            let _ = parse_f64_reply(&v);
            let _ = parse_int_reply(&v);
            let _ = parse_f64_list(&v, 4);
            let _ = parse_idn(&v);
            let _ = parse_scpi_error(&v);
            let _ = parse_perturber_reply(&v);
        }

        // Round trip: what an instrument prints, the parser reads back exactly.
        #[test]
        fn numbers_round_trip(x in -1.0e6f64..1.0e6) {
            let s = format!("{x:+.15E}");
            let back = parse_f64_reply(s.as_bytes()).unwrap();
            prop_assert!((back - x).abs() <= 1e-14 * x.abs().max(1e-300));
        }
    }
}
