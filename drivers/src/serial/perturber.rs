//! A serial bead perturber (a solenoid tapper or bead dropper behind a small relay board).
//!
//! # Line protocol
//!
//! ASCII, 9600 8N1, no flow control. Commands and replies are one line each, ending in LF (a CR
//! before it is ignored). Every command gets exactly one reply.
//!
//! | command           | reply                          | meaning |
//! |-------------------|--------------------------------|---------|
//! | `ID?`             | `<maker>,PERTURBER,<serial>,<firmware>` | identity (IEEE 488.2 style) |
//! | `STAT?`           | `READY` \| `BUSY` \| `FAULT <text>` | state |
//! | `CNT?`            | `OK <n>`                       | kicks done since power-up |
//! | `KICK <x>,<y>,<s>`| `OK <n>` \| `ERR <code> <text>` | one kick at x, y (cm from the plate centre), speed s (m/s); n = counter after it |
//! | `RST`             | `OK <n>`                       | clears a fault (the counter is kept) |
//!
//! Error codes: 1 syntax, 2 out of range, 3 interlock (lid open, arm disabled), 4 busy.
//!
//! A kick cannot be undone or safely repeated, so a `KICK` is never blindly retried: after a
//! timeout or a garbled reply the driver reads `CNT?` and retries only if the counter shows the
//! kick did not happen.

use super::error::{SerialError, check_range};
use super::link::{LinkConfig, SerialLink};
use super::parse::{self, Identity, PerturberReply};
use crate::perturber::{PerturbKick, Perturber};

/// How the perturber is set up.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SerialPerturberConfig {
    pub link: LinkConfig,
    /// Kicks further from the centre than this are refused before anything is sent, cm.
    pub max_radius_cm: f64,
    /// Largest kick speed, m/s.
    pub max_speed_m_per_s: f64,
}

impl Default for SerialPerturberConfig {
    fn default() -> Self {
        Self {
            link: LinkConfig::default(),
            max_radius_cm: 6.0,
            max_speed_m_per_s: 1.0,
        }
    }
}

/// A connected perturber.
pub struct SerialPerturber {
    link: SerialLink,
    cfg: SerialPerturberConfig,
    identity: Identity,
}

const DEVICE: &str = "perturber";

fn parse_count(bytes: &[u8]) -> Result<u64, parse::ParseError> {
    match parse::parse_perturber_reply(bytes)? {
        PerturberReply::Ok(n) => Ok(n),
        other => Err(parse::ParseError::Unexpected(format!("{other:?}"))),
    }
}

impl SerialPerturber {
    /// Opens the port, checks `ID?` and that the perturber is not faulted.
    pub fn open(cfg: SerialPerturberConfig) -> Result<Self, SerialError> {
        let mut link = SerialLink::open(DEVICE, cfg.link.clone())?;
        let identity = link.query("ID?", parse::parse_idn)?;
        if identity.model != "PERTURBER" {
            return Err(SerialError::InvalidReply {
                device: DEVICE.into(),
                command: "ID?".into(),
                reply: identity.to_string(),
                detail: "not a perturber".into(),
            });
        }
        let mut me = Self {
            link,
            cfg,
            identity,
        };
        me.state()?;
        Ok(me)
    }

    pub fn identity(&self) -> &Identity {
        &self.identity
    }
    pub fn link(&self) -> &SerialLink {
        &self.link
    }

    /// `STAT?`: Ok if ready; a fault is an `Interlock` error, busy is `Other`.
    pub fn state(&mut self) -> Result<(), SerialError> {
        match self.link.query("STAT?", parse::parse_perturber_reply)? {
            PerturberReply::Ready => Ok(()),
            PerturberReply::Fault(t) => Err(SerialError::Interlock {
                device: DEVICE.into(),
                detail: t,
            }),
            other => Err(SerialError::Other {
                device: DEVICE.into(),
                detail: format!("not ready: {other:?}"),
            }),
        }
    }

    /// Kicks done since power-up.
    pub fn count(&mut self) -> Result<u64, SerialError> {
        self.link.query("CNT?", parse_count)
    }
}

impl Perturber for SerialPerturber {
    type Error = SerialError;

    fn perturb(&mut self, kick: PerturbKick) -> Result<(), SerialError> {
        let r = kick.x_cm.hypot(kick.y_cm);
        check_range(DEVICE, "kick radius (cm)", r, 0.0, self.cfg.max_radius_cm)?;
        check_range(
            DEVICE,
            "kick speed (m/s)",
            kick.speed_m_per_s,
            0.0,
            self.cfg.max_speed_m_per_s,
        )?;
        let cmd = format!(
            "KICK {:.3},{:.3},{:.4}",
            kick.x_cm, kick.y_cm, kick.speed_m_per_s
        );
        let before = self.count()?;
        for _ in 0..=self.link.config().retries {
            // One attempt only per send: a lost reply must not turn into a second kick.
            let reply = self.link.query_once(&cmd, parse::parse_perturber_reply);
            match reply {
                Ok(PerturberReply::Ok(n)) if n == before + 1 => return Ok(()),
                Ok(PerturberReply::Err { code: 2, text }) => {
                    return Err(SerialError::OutOfRange {
                        device: DEVICE.into(),
                        what: format!("kick ({text})"),
                        value: r,
                        min: 0.0,
                        max: self.cfg.max_radius_cm,
                    });
                }
                Ok(PerturberReply::Err { code: 3, text }) => {
                    return Err(SerialError::Interlock {
                        device: DEVICE.into(),
                        detail: text,
                    });
                }
                Ok(other) => {
                    tracing::warn!(?other, "unexpected perturber reply; checking the counter");
                }
                Err(e) => {
                    tracing::warn!(error = %e, "perturber kick not confirmed; checking the counter");
                }
            }
            match self.count()? {
                n if n == before + 1 => return Ok(()),
                n if n == before => continue,
                n => {
                    return Err(SerialError::Other {
                        device: DEVICE.into(),
                        detail: format!("kick counter jumped from {before} to {n}"),
                    });
                }
            }
        }
        Err(SerialError::Timeout {
            device: DEVICE.into(),
            timeout_ms: self.link.timeout_for(&cmd, 32).as_millis() as u64,
            command: cmd,
            attempts: self.link.config().retries + 1,
        })
    }
}
