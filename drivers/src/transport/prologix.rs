//! A Prologix GPIB-USB (virtual serial port) or GPIB-ETHERNET (TCP port 1234) controller in
//! front of a GPIB instrument, driven with the adapter's own `++` commands (Prologix GPIB-USB
//! controller user manual, ch. 8).
//!
//! On open the adapter is put in controller mode (`++mode 1`) with read-after-write off
//! (`++auto 0`: with it on, every set command would address the instrument to talk and an
//! instrument with nothing to say would log a query error), EOI asserted with the last byte sent
//! (`++eoi 1`), LF appended to what goes to the instrument (`++eos 2`), LF appended to what comes
//! back when the instrument asserts EOI (`++eot_enable 1`, `++eot_char 10`, so a reply that ends
//! in EOI alone still ends a line here), a read timeout (`++read_tmo_ms`, at most 3000 ms), and
//! the instrument's primary address (`++addr N`, read back). Configuration changes are not
//! written to the adapter's EEPROM (`++savecfg 0`). After a query the reply is fetched with
//! `++read eoi`. CR, LF, ESC and `+` inside a command are escaped with ESC, as the manual asks.

use std::time::Duration;

use super::interface::{Transport, TransportError, read_line_raw};

const ESC: char = '\u{1b}';

pub struct PrologixTransport {
    inner: Box<dyn Transport>,
    gpib_address: u8,
}

/// Escapes the characters the adapter would otherwise take for its own (manual §7.1).
pub fn escape(line: &str) -> String {
    let mut out = String::with_capacity(line.len() + 4);
    for c in line.chars() {
        if matches!(c, '\r' | '\n' | ESC | '+') {
            out.push(ESC);
        }
        out.push(c);
    }
    out
}

impl PrologixTransport {
    /// Configures the adapter on `inner` for the instrument at `gpib_address` (0–30).
    pub fn open(
        mut inner: Box<dyn Transport>,
        gpib_address: u8,
        timeout: Duration,
    ) -> Result<Self, String> {
        if gpib_address > 30 {
            return Err(format!(
                "GPIB address {gpib_address} is outside 0–30 (Prologix ++addr)"
            ));
        }
        let tmo_ms = timeout.as_millis().clamp(1, 3000);
        let setup = [
            "++savecfg 0".to_string(),
            "++mode 1".to_string(),
            "++auto 0".to_string(),
            "++eoi 1".to_string(),
            "++eos 2".to_string(),
            "++eot_enable 1".to_string(),
            "++eot_char 10".to_string(),
            format!("++read_tmo_ms {tmo_ms}"),
            format!("++addr {gpib_address}"),
        ];
        let what = inner.describe();
        for cmd in &setup {
            inner
                .send_line(cmd, false)
                .map_err(|e| format!("GPIB adapter on {what}: `{cmd}` not sent: {e:?}"))?;
        }
        inner.clear_input();
        inner
            .send_line("++addr", false)
            .map_err(|e| format!("GPIB adapter on {what}: `++addr` not sent: {e:?}"))?;
        let wait = timeout + inner.turnaround();
        let reply = read_line_raw(inner.as_mut(), wait)
            .map_err(|e| format!("GPIB adapter on {what}: no reply to `++addr` ({e:?}): is it a Prologix-compatible controller?"))?;
        let addr: Option<u8> = reply.split_whitespace().next().and_then(|a| a.parse().ok());
        if addr != Some(gpib_address) {
            return Err(format!(
                "GPIB adapter on {what}: `++addr` reads back {reply:?}, expected {gpib_address}"
            ));
        }
        Ok(Self {
            inner,
            gpib_address,
        })
    }
}

impl Transport for PrologixTransport {
    fn send_line(&mut self, line: &str, reply_expected: bool) -> Result<(), TransportError> {
        self.inner.send_line(&escape(line), false)?;
        if reply_expected {
            self.inner.send_line("++read eoi", false)?;
        }
        Ok(())
    }

    fn read_some(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        self.inner.read_some(buf, timeout)
    }

    fn clear_input(&mut self) {
        self.inner.clear_input();
    }

    fn byte_time(&self) -> Duration {
        self.inner.byte_time()
    }

    fn turnaround(&self) -> Duration {
        // The adapter's own handling of the command and of `++read` on top of the medium's.
        self.inner.turnaround() + Duration::from_millis(50)
    }

    fn is_gpib(&self) -> bool {
        true
    }

    fn describe(&self) -> String {
        format!(
            "GPIB address {} via Prologix adapter on {}",
            self.gpib_address,
            self.inner.describe()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_what_the_adapter_would_interpret() {
        assert_eq!(escape("FREQ 1.0E+03"), "FREQ 1.0E\u{1b}+03");
        assert_eq!(escape("*IDN?"), "*IDN?");
        assert_eq!(escape("a\rb"), "a\u{1b}\rb");
    }
}
