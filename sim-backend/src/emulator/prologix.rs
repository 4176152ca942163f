//! An emulated Prologix GPIB-USB controller (user manual ch. 6–8) on its own pseudo-terminal,
//! with the emulated SR830 on its GPIB bus.
//!
//! Lines from the host end at an unescaped CR or LF; a line starting with `++` is a controller
//! command, anything else goes to the instrument at `++addr` (ESC-escaped CR, LF, ESC and `+`
//! unescaped). Commands: `++addr [pad]`, `++auto 0|1` (read-after-write), `++eoi 0|1`,
//! `++eos 0-3`, `++eot_enable 0|1`, `++eot_char n`, `++mode 0|1`, `++read [eoi|n]`,
//! `++read_tmo_ms n` (1–3000), `++clr` (device clear: the instrument's output queue), `++loc`,
//! `++llo`, `++ifc`, `++rst`, `++savecfg 0|1`, `++spoll [pad]` (the instrument's serial poll
//! status byte), `++srq`, `++trg`, `++status`, `++ver`, `++help`; an unknown one gets
//! "Unrecognized command". The instrument's replies sit in its GPIB output queue until read
//! (`++read`, or at once with `++auto 1`); a read with nothing queued returns nothing, as when
//! the adapter's read times out. Each reply ends in LF with EOI, to which `++eot_enable 1`
//! appends `++eot_char`.

use std::collections::VecDeque;

use super::bench::{Bench, Instrument, Interface};
use super::sr830::Sr830Emulator;

const ESC: u8 = 27;

/// The adapter's settings and the instrument behind it.
pub struct PrologixAdapter {
    sr830: Sr830Emulator,
    /// The SR830's GPIB address (its default is 8).
    instrument_address: u8,
    addr: u8,
    auto: bool,
    eoi: bool,
    eos: u8,
    eot_enable: bool,
    eot_char: u8,
    controller: bool,
    read_tmo_ms: u32,
    savecfg: bool,
    /// The SR830's GPIB output queue.
    queue: VecDeque<String>,
}

impl PrologixAdapter {
    pub fn new(instrument_address: u8) -> Self {
        Self {
            sr830: Sr830Emulator::new("sr830_gpib"),
            instrument_address,
            addr: 10,
            auto: false,
            eoi: true,
            eos: 0,
            eot_enable: false,
            eot_char: 0,
            controller: true,
            read_tmo_ms: 500,
            savecfg: true,
            queue: VecDeque::new(),
        }
    }

    fn reset(&mut self) {
        let keep = (std::mem::take(&mut self.queue), self.instrument_address);
        *self = Self::new(keep.1);
        self.queue = keep.0;
    }

    /// One read from the instrument: the next reply, terminated as the host sees it.
    fn read_one(&mut self) -> Option<String> {
        let mut r = self.queue.pop_front()?;
        r.push('\n');
        if self.eot_enable && self.eot_char < 128 {
            r.push(char::from(self.eot_char));
        }
        Some(r)
    }

    fn listening(&self) -> bool {
        self.controller && self.addr == self.instrument_address
    }

    fn command(&mut self, cmd: &str, bench: &mut Bench) -> Vec<String> {
        let mut words = cmd.split_whitespace();
        let name = words.next().unwrap_or("").to_ascii_lowercase();
        let args: Vec<&str> = words.collect();
        let num = |i: usize| args.get(i).and_then(|a| a.parse::<u32>().ok());
        let reply = |s: String| vec![format!("{s}\r\n")];
        let flag = |cur: &mut bool| -> Vec<String> {
            match args.first().copied() {
                None => vec![format!("{}\r\n", u8::from(*cur))],
                Some("0") => {
                    *cur = false;
                    Vec::new()
                }
                Some("1") => {
                    *cur = true;
                    Vec::new()
                }
                Some(_) => vec!["Error\r\n".to_string()],
            }
        };
        match name.as_str() {
            "addr" => match num(0) {
                None if args.is_empty() => reply(self.addr.to_string()),
                Some(a) if a <= 30 => {
                    self.addr = a as u8;
                    Vec::new()
                }
                _ => reply("Error".into()),
            },
            "auto" => flag(&mut self.auto),
            "eoi" => flag(&mut self.eoi),
            "eot_enable" => flag(&mut self.eot_enable),
            "savecfg" => flag(&mut self.savecfg),
            "mode" => flag(&mut self.controller),
            "eos" => match num(0) {
                None if args.is_empty() => reply(self.eos.to_string()),
                Some(e) if e <= 3 => {
                    self.eos = e as u8;
                    Vec::new()
                }
                _ => reply("Error".into()),
            },
            "eot_char" => match num(0) {
                None if args.is_empty() => reply(self.eot_char.to_string()),
                Some(c) if c <= 255 => {
                    self.eot_char = c as u8;
                    Vec::new()
                }
                _ => reply("Error".into()),
            },
            "read_tmo_ms" => match num(0) {
                None if args.is_empty() => reply(self.read_tmo_ms.to_string()),
                Some(t) if (1..=3000).contains(&t) => {
                    self.read_tmo_ms = t;
                    Vec::new()
                }
                _ => reply("Error".into()),
            },
            "read" => {
                if !self.listening() {
                    return Vec::new();
                }
                match args.first().map(|a| a.to_ascii_lowercase()) {
                    // Until EOI: one reply. Until a character or the timeout: all there is.
                    Some(a) if a == "eoi" => self.read_one().into_iter().collect(),
                    _ => {
                        let mut out = Vec::new();
                        while let Some(r) = self.read_one() {
                            out.push(r);
                        }
                        out
                    }
                }
            }
            "clr" => {
                self.queue.clear();
                Vec::new()
            }
            "spoll" => {
                let a = num(0).map_or(self.addr, |a| a as u8);
                if a == self.instrument_address {
                    bench.sync();
                    reply(bench.sr830.status_byte().to_string())
                } else {
                    Vec::new()
                }
            }
            "srq" => reply("0".into()),
            "status" => reply("0".into()),
            "trg" | "loc" | "llo" | "ifc" => Vec::new(),
            "rst" => {
                self.reset();
                Vec::new()
            }
            "ver" => reply("Prologix GPIB-USB Controller version 6.107".into()),
            "help" => reply("++addr ++auto ++clr ++eoi ++eos ++eot_enable ++eot_char ++ifc ++llo ++loc ++mode ++read ++read_tmo_ms ++rst ++savecfg ++spoll ++srq ++status ++trg ++ver ++help".into()),
            _ => reply("Unrecognized command".into()),
        }
    }
}

impl Instrument for PrologixAdapter {
    fn name(&self) -> &'static str {
        "sr830_gpib"
    }
    fn terminator(&self) -> &'static [u8] {
        b""
    }
    /// Lines end at an unescaped CR or LF; the escapes stay in the line for `handle`.
    fn take_line(&self, rx: &mut Vec<u8>) -> Option<Vec<u8>> {
        let mut i = 0;
        while i < rx.len() {
            match rx[i] {
                ESC => i += 2,
                b'\r' | b'\n' => {
                    let line: Vec<u8> = rx.drain(..=i).take(i).collect();
                    return Some(line);
                }
                _ => i += 1,
            }
        }
        None
    }
    fn handle(&mut self, line: &str, bench: &mut Bench, _iface: Interface) -> Vec<String> {
        if let Some(cmd) = line.strip_prefix("++") {
            return self.command(cmd, bench);
        }
        let mut data = String::with_capacity(line.len());
        let mut escaped = false;
        for c in line.chars() {
            if !escaped && c == char::from(ESC) {
                escaped = true;
                continue;
            }
            escaped = false;
            data.push(c);
        }
        if !self.listening() {
            return Vec::new();
        }
        let replies = self.sr830.handle(&data, bench, Interface::Gpib);
        self.queue.extend(replies);
        // The SR830's output queue holds 256 characters; keep a bounded number of replies.
        while self.queue.len() > 64 {
            self.queue.pop_front();
        }
        if self.auto {
            self.read_one().into_iter().collect()
        } else {
            Vec::new()
        }
    }
}
