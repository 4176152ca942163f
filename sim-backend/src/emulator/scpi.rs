//! SCPI parsing as IEEE 488.2 and the SCPI standard define it, for the emulated generator:
//! program messages split at `;` (outside quotes), headers matched node by node against
//! `[OPTional:]LONGform` patterns in either their short (upper-case part) or long form, in any
//! case, with a leading `:` resetting the path and a header after `;` relative to the previous
//! one's path; parameters split at `,`, numbers with optional unit suffixes and `MIN`/`MAX`/`DEF`.

/// One node of a header pattern: `SOURce` (short form `SOUR`), optional if bracketed.
#[derive(Debug, Clone)]
struct PatternNode {
    long: String,
    short: String,
    optional: bool,
}

/// A compiled header pattern such as `[SOURce:]VOLTage[:LEVel][:IMMediate][:AMPLitude]`.
#[derive(Debug, Clone)]
pub struct Pattern {
    nodes: Vec<PatternNode>,
}

impl Pattern {
    pub fn new(spec: &str) -> Self {
        let mut nodes = Vec::new();
        let mut rest = spec;
        while !rest.is_empty() {
            let (optional, body, tail) = if let Some(r) = rest.strip_prefix('[') {
                let end = r.find(']').unwrap_or(r.len());
                (true, &r[..end], r.get(end + 1..).unwrap_or(""))
            } else {
                let end = rest.find(['[', ':']).unwrap_or(rest.len());
                let end = if end == 0 { 1 } else { end };
                (false, &rest[..end], &rest[end..])
            };
            let name = body.trim_matches(':');
            if !name.is_empty() {
                nodes.push(PatternNode {
                    long: name.to_ascii_uppercase(),
                    short: name.chars().filter(|c| !c.is_ascii_lowercase()).collect(),
                    optional,
                });
            }
            rest = tail;
        }
        Self { nodes }
    }

    /// True if the input header nodes (already upper-case) match this pattern.
    pub fn matches(&self, input: &[String]) -> bool {
        fn go(p: &[PatternNode], i: &[String]) -> bool {
            match (p.first(), i.first()) {
                (None, None) => true,
                (None, Some(_)) => false,
                (Some(n), None) => n.optional && go(&p[1..], i),
                (Some(n), Some(w)) => {
                    ((*w == n.long || *w == n.short) && go(&p[1..], &i[1..]))
                        || (n.optional && go(&p[1..], i))
                }
            }
        }
        go(&self.nodes, input)
    }
}

/// One parsed program message unit.
#[derive(Debug, Clone, PartialEq)]
pub struct Unit {
    /// Upper-case header nodes with the compound path applied (`["VOLT", "OFFS"]`), or one
    /// node holding a common command (`["*IDN"]`).
    pub nodes: Vec<String>,
    pub query: bool,
    pub params: Vec<String>,
}

/// Why a message unit could not be parsed: the SCPI error to queue.
pub type ScpiErr = (i32, &'static str);

pub const UNDEFINED_HEADER: ScpiErr = (-113, "Undefined header");
pub const SYNTAX_ERROR: ScpiErr = (-102, "Syntax error");
pub const DATA_TYPE_ERROR: ScpiErr = (-104, "Data type error");
pub const PARAMETER_NOT_ALLOWED: ScpiErr = (-108, "Parameter not allowed");
pub const MISSING_PARAMETER: ScpiErr = (-109, "Missing parameter");
pub const INVALID_SUFFIX: ScpiErr = (-131, "Invalid suffix");
pub const SUFFIX_NOT_ALLOWED: ScpiErr = (-138, "Suffix not allowed");
pub const SETTINGS_CONFLICT: ScpiErr = (-221, "Settings conflict");
pub const CLIPPED_UPPER: ScpiErr = (-222, "Data out of range;value clipped to upper limit");
pub const CLIPPED_LOWER: ScpiErr = (-222, "Data out of range;value clipped to lower limit");
pub const ILLEGAL_PARAMETER: ScpiErr = (-224, "Illegal parameter value");
pub const QUEUE_OVERFLOW: ScpiErr = (-350, "Queue overflow");

/// Splits a program message at `;` outside double quotes.
pub fn split_units(line: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut quoted = false;
    let mut start = 0;
    for (i, c) in line.char_indices() {
        match c {
            '"' => quoted = !quoted,
            ';' if !quoted => {
                out.push(&line[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    out.push(&line[start..]);
    out
}

/// Parses one unit; `path` is the compound path left by the previous unit (updated here).
pub fn parse_unit(text: &str, path: &mut Vec<String>) -> Result<Option<Unit>, ScpiErr> {
    let t = text.trim();
    if t.is_empty() {
        return Ok(None);
    }
    let (header, rest) = match t.find(|c: char| c.is_ascii_whitespace()) {
        Some(i) => (&t[..i], t[i..].trim()),
        None => (t, ""),
    };
    let (header, query) = match header.strip_suffix('?') {
        Some(h) => (h, true),
        None => (header, false),
    };
    if header.is_empty() {
        return Err(SYNTAX_ERROR);
    }
    let params = split_params(rest)?;
    if let Some(common) = header.strip_prefix('*') {
        if common.is_empty() || !common.chars().all(|c| c.is_ascii_alphabetic()) {
            return Err(UNDEFINED_HEADER);
        }
        return Ok(Some(Unit {
            nodes: vec![format!("*{}", common.to_ascii_uppercase())],
            query,
            params,
        }));
    }
    let absolute = header.starts_with(':');
    let words: Vec<String> = header
        .trim_start_matches(':')
        .split(':')
        .map(|w| w.to_ascii_uppercase())
        .collect();
    if words
        .iter()
        .any(|w| w.is_empty() || !w.chars().all(|c| c.is_ascii_alphanumeric()))
    {
        return Err(SYNTAX_ERROR);
    }
    let mut nodes = if absolute { Vec::new() } else { path.clone() };
    nodes.extend(words);
    *path = nodes[..nodes.len() - 1].to_vec();
    Ok(Some(Unit {
        nodes,
        query,
        params,
    }))
}

fn split_params(rest: &str) -> Result<Vec<String>, ScpiErr> {
    if rest.is_empty() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    let mut quoted = false;
    let mut cur = String::new();
    for c in rest.chars() {
        match c {
            '"' => {
                quoted = !quoted;
                cur.push(c);
            }
            ',' if !quoted => {
                out.push(cur.trim().to_string());
                cur.clear();
            }
            _ => cur.push(c),
        }
    }
    out.push(cur.trim().to_string());
    if quoted || out.iter().any(|p| p.is_empty()) {
        return Err(SYNTAX_ERROR);
    }
    Ok(out)
}

/// What kind of quantity a numeric parameter is (which suffixes it takes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    Frequency,
    /// An amplitude: V, MV, and the amplitude units VPP, MVPP, VRMS, MVRMS, DBM.
    Amplitude,
    /// A plain voltage (offset, high, low levels): V, MV.
    Voltage,
    Time,
    Resistance,
    /// No unit (percent, counts).
    Plain,
}

/// An amplitude unit given as a suffix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AmplUnit {
    Vpp,
    Vrms,
    Dbm,
}

/// A numeric parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Num {
    Value(f64),
    /// A value with an amplitude unit that overrides `VOLT:UNIT` for this command.
    Amplitude(f64, AmplUnit),
    Min,
    Max,
    Def,
    /// `INFinity` (for `OUTP:LOAD`).
    Inf,
}

/// Parses a numeric parameter with an optional suffix allowed for `q`.
pub fn numeric(p: &str, q: Quantity) -> Result<Num, ScpiErr> {
    let u = p.trim().to_ascii_uppercase();
    match u.as_str() {
        "MIN" | "MINIMUM" => return Ok(Num::Min),
        "MAX" | "MAXIMUM" => return Ok(Num::Max),
        "DEF" | "DEFAULT" => return Ok(Num::Def),
        "INF" | "INFINITY" if q == Quantity::Resistance => return Ok(Num::Inf),
        _ => {}
    }
    // Mantissa and exponent, then an optional suffix.
    let b = u.as_bytes();
    let mut end = 0;
    if end < b.len() && (b[end] == b'+' || b[end] == b'-') {
        end += 1;
    }
    while end < b.len() && (b[end].is_ascii_digit() || b[end] == b'.') {
        end += 1;
    }
    if end < b.len() && b[end] == b'E' {
        let mut k = end + 1;
        if k < b.len() && (b[k] == b'+' || b[k] == b'-') {
            k += 1;
        }
        if k < b.len() && b[k].is_ascii_digit() {
            while k < b.len() && b[k].is_ascii_digit() {
                k += 1;
            }
            end = k;
        }
    }
    let (mantissa, suffix) = (&u[..end], u[end..].trim());
    let v: f64 = mantissa.parse().map_err(|_| DATA_TYPE_ERROR)?;
    if !v.is_finite() {
        return Err(DATA_TYPE_ERROR);
    }
    if suffix.is_empty() {
        return Ok(Num::Value(v));
    }
    // Division by the exact power of ten for the small prefixes: 10 US is then exactly 1E-5.
    let scaled = |k: f64| {
        Ok(Num::Value(if k < 1.0 {
            v / (1.0 / k).round()
        } else {
            v * k
        }))
    };
    match (q, suffix) {
        (Quantity::Frequency, "HZ") => scaled(1.0),
        (Quantity::Frequency, "KHZ") => scaled(1e3),
        // SCPI's exception: MHZ is megahertz.
        (Quantity::Frequency, "MHZ") => scaled(1e6),
        (Quantity::Amplitude | Quantity::Voltage, "V") => scaled(1.0),
        (Quantity::Amplitude | Quantity::Voltage, "MV") => scaled(1e-3),
        (Quantity::Amplitude, "VPP") => Ok(Num::Amplitude(v, AmplUnit::Vpp)),
        (Quantity::Amplitude, "MVPP") => Ok(Num::Amplitude(v / 1e3, AmplUnit::Vpp)),
        (Quantity::Amplitude, "VRMS") => Ok(Num::Amplitude(v, AmplUnit::Vrms)),
        (Quantity::Amplitude, "MVRMS") => Ok(Num::Amplitude(v / 1e3, AmplUnit::Vrms)),
        (Quantity::Amplitude, "DBM") => Ok(Num::Amplitude(v, AmplUnit::Dbm)),
        (Quantity::Time, "S") => scaled(1.0),
        (Quantity::Time, "MS") => scaled(1e-3),
        (Quantity::Time, "US") => scaled(1e-6),
        (Quantity::Time, "NS") => scaled(1e-9),
        (Quantity::Resistance, "OHM") => scaled(1.0),
        (Quantity::Resistance, "KOHM") => scaled(1e3),
        (Quantity::Plain, _) => Err(SUFFIX_NOT_ALLOWED),
        _ => Err(INVALID_SUFFIX),
    }
}

/// Parses a boolean: `ON`/`OFF` or a number (non-zero is on).
pub fn boolean(p: &str) -> Result<bool, ScpiErr> {
    match p.trim().to_ascii_uppercase().as_str() {
        "ON" => Ok(true),
        "OFF" => Ok(false),
        other => other
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .map(|v| v.round() != 0.0)
            .ok_or(ILLEGAL_PARAMETER),
    }
}

/// Matches a character parameter against `[Long form]` choices; returns the index.
pub fn choice(p: &str, choices: &[&str]) -> Result<usize, ScpiErr> {
    let u = p.trim().to_ascii_uppercase();
    choices
        .iter()
        .position(|c| {
            let short: String = c.chars().filter(|c| !c.is_ascii_lowercase()).collect();
            u == c.to_ascii_uppercase() || u == short
        })
        .ok_or(ILLEGAL_PARAMETER)
}

/// The short form of a choice (`SINusoid` → `SIN`), as queries reply.
pub fn short_form(choice: &str) -> String {
    choice.chars().filter(|c| !c.is_ascii_lowercase()).collect()
}

/// A number as the 33220A prints it: `+1.000000000000000E+03`.
pub fn nr3(v: f64) -> String {
    // 15 significant digits (a double holds them all), printed as the instrument's 16.
    let s = format!("{v:+.14E}");
    // Rust prints the exponent without sign padding (`E3`); the instrument prints `E+03`.
    match s.split_once('E') {
        Some((m, e)) => {
            let (sign, digits) = match e.strip_prefix('-') {
                Some(d) => ('-', d),
                None => ('+', e),
            };
            format!("{m}0E{sign}{digits:0>2}")
        }
        None => s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns_match_short_and_long_forms_with_optional_nodes() {
        let p = Pattern::new("[SOURce:]VOLTage[:LEVel][:IMMediate][:AMPLitude]");
        let w = |s: &str| -> Vec<String> { s.split(':').map(|x| x.to_string()).collect() };
        for ok in [
            "VOLT",
            "VOLTAGE",
            "SOUR:VOLT",
            "SOURCE:VOLTAGE:LEVEL:IMMEDIATE:AMPLITUDE",
            "VOLT:AMPL",
        ] {
            assert!(p.matches(&w(ok)), "{ok}");
        }
        for bad in ["VOL", "VOLTA", "SOUR", "VOLT:OFFS", "VOLT:LEV:AMPL:IMM"] {
            assert!(!p.matches(&w(bad)), "{bad}");
        }
    }

    #[test]
    fn compound_paths_numbers_and_suffixes() {
        let mut path = Vec::new();
        let u = parse_unit("VOLT:UNIT VPP", &mut path).unwrap().unwrap();
        assert_eq!(u.nodes, ["VOLT", "UNIT"]);
        let u = parse_unit("OFFS 0", &mut path).unwrap().unwrap();
        assert_eq!(u.nodes, ["VOLT", "OFFS"]);
        let u = parse_unit(":FREQ? MAX", &mut path).unwrap().unwrap();
        assert_eq!(
            (u.nodes.clone(), u.query, u.params.clone()),
            (vec!["FREQ".to_string()], true, vec!["MAX".to_string()])
        );
        let u = parse_unit("*idn?", &mut path).unwrap().unwrap();
        assert_eq!(u.nodes, ["*IDN"]);
        assert_eq!(
            numeric("1.5 KHZ", Quantity::Frequency),
            Ok(Num::Value(1500.0))
        );
        assert_eq!(numeric("2mhz", Quantity::Frequency), Ok(Num::Value(2e6)));
        assert_eq!(
            numeric("+1.0E+03", Quantity::Frequency),
            Ok(Num::Value(1000.0))
        );
        assert_eq!(numeric("100 mV", Quantity::Amplitude), Ok(Num::Value(0.1)));
        assert_eq!(
            numeric("0.5VRMS", Quantity::Amplitude),
            Ok(Num::Amplitude(0.5, AmplUnit::Vrms))
        );
        assert_eq!(numeric("1 HZ", Quantity::Amplitude), Err(INVALID_SUFFIX));
        assert_eq!(numeric("abc", Quantity::Frequency), Err(DATA_TYPE_ERROR));
        assert_eq!(numeric("min", Quantity::Frequency), Ok(Num::Min));
        assert_eq!(nr3(1000.0), "+1.000000000000000E+03");
        assert_eq!(nr3(9.9e37), "+9.900000000000000E+37");
        assert_eq!(nr3(-0.02), "-2.000000000000000E-02");
        assert_eq!(split_units("A \"x;y\";B"), vec!["A \"x;y\"", "B"]);
    }
}
