//! A setting made and read back: the one loop every serial driver uses to change an instrument's
//! state.
//!
//! [`set_verified`] sends the command, runs the driver's check after it (the SCPI error queue,
//! `*OPC?`, or nothing), queries the setting back through a validating parser and accepts the
//! reply or tries again, within the link's retry budget (`retries` extra attempts). A setting
//! that never reads back right is an [`SerialError::InvalidReply`] naming the command, the last
//! read-back and what did not take; an error of the link itself (timeout, disconnect, a reply
//! the parser rejects after the link's own retries) ends the loop at once.

use std::fmt::Debug;

use super::error::SerialError;
use super::link::Link;
use super::parse::ParseError;

/// One setting: the command that makes it, the query that reads it back, and what a refusal
/// says did not take (e.g. "setting did not take (read back differs)").
pub(crate) struct Setting<'a> {
    pub command: &'a str,
    pub query: &'a str,
    pub detail: &'a str,
}

/// Sends `setting.command`, runs `after_send`, reads `setting.query` back with `parse` until
/// `accept` takes the read-back (at most `1 + retries` times).
pub(crate) fn set_verified<T: Debug>(
    link: &mut Link,
    setting: &Setting<'_>,
    parse: impl Fn(&[u8]) -> Result<T, ParseError>,
    mut after_send: impl FnMut(&mut Link) -> Result<(), SerialError>,
    accept: impl Fn(&T) -> bool,
) -> Result<(), SerialError> {
    let mut last = None;
    for _ in 0..=link.config().retries {
        link.send(setting.command)?;
        after_send(link)?;
        let back = link.query(setting.query, &parse)?;
        if accept(&back) {
            return Ok(());
        }
        last = Some(back);
    }
    Err(SerialError::InvalidReply {
        device: link.device().into(),
        command: setting.command.into(),
        reply: format!("{last:?}"),
        detail: setting.detail.into(),
    })
}

/// No check between the command and its read-back.
pub(crate) fn nothing(_: &mut Link) -> Result<(), SerialError> {
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::io::{BufRead, BufReader, Write};
    use std::net::TcpListener;

    use super::*;
    use crate::serial::link::LinkConfig;
    use crate::serial::parse::parse_int_reply;

    /// An instrument on a loopback socket that reads `SENS?` back as `replies` says, one per
    /// query (the last one repeated); returns the set commands it was sent.
    fn instrument(
        replies: &'static [&'static str],
    ) -> (String, std::thread::JoinHandle<Vec<String>>) {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
        let addr = listener.local_addr().expect("addr").to_string();
        let server = std::thread::spawn(move || {
            let (s, _) = listener.accept().expect("accept");
            let mut w = s.try_clone().expect("clone");
            let (mut sets, mut queries) = (Vec::new(), 0);
            for line in BufReader::new(s).lines() {
                let Ok(line) = line else { break };
                let line = line.trim().to_string();
                if line.ends_with('?') {
                    let r = replies[queries.min(replies.len() - 1)];
                    queries += 1;
                    let _ = w.write_all(format!("{r}\n").as_bytes());
                } else if !line.is_empty() {
                    sets.push(line);
                }
            }
            sets
        });
        (addr, server)
    }

    fn link(addr: &str, retries: u32) -> Link {
        let mut cfg = LinkConfig::tcp(addr).with_timeout_ms(2000);
        cfg.retries = retries;
        Link::open("test", cfg).expect("open")
    }

    const SENS_3: Setting<'static> = Setting {
        command: "SENS 3",
        query: "SENS?",
        detail: "setting did not take (read back differs)",
    };

    #[test]
    fn a_setting_that_never_reads_back_right_is_refused_after_its_retries() {
        let (addr, server) = instrument(&["7"]);
        let mut l = link(&addr, 2);
        let e = set_verified(&mut l, &SENS_3, parse_int_reply, nothing, |&b| b == 3)
            .expect_err("the read-back is always 7");
        assert_eq!(
            e,
            SerialError::InvalidReply {
                device: "test".into(),
                command: "SENS 3".into(),
                reply: "Some(7)".into(),
                detail: "setting did not take (read back differs)".into(),
            }
        );
        drop(l);
        assert_eq!(
            server.join().expect("server"),
            ["SENS 3"; 3],
            "1 + 2 retries"
        );
    }

    #[test]
    fn a_setting_that_reads_back_right_on_the_second_try_is_taken() {
        let (addr, server) = instrument(&["7", "3"]);
        let mut l = link(&addr, 2);
        let mut checks = 0;
        let count = |_: &mut Link| {
            checks += 1;
            Ok(())
        };
        set_verified(&mut l, &SENS_3, parse_int_reply, count, |&b| b == 3).expect("taken");
        assert_eq!(checks, 2, "the check after each send");
        drop(l);
        assert_eq!(server.join().expect("server"), ["SENS 3"; 2]);
    }
}
