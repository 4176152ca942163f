//! The blocking driver: runs a [`ControlLoop`] against real or simulated instruments.
//!
//! Each [`step`] reads one accelerometer block, feeds it to the loop and applies the answer to the
//! drive source. Every path that stops the loop ends with the drive at 0 V and the output off;
//! if even that fails, the error is [`ControlError::DriveNotSafe`] — the one error a caller must
//! treat as an emergency. With the simulated shaker, time is virtual: reading a block advances
//! it, so a run takes as long as the CPU needs.
//!
//! The functions take one object that is both the drive and the accelerometer (the simulated
//! shaker is); separate instruments are joined with [`Instruments`].

use shaker_drivers::{AccelBlock, Accelerometer, DriveSource, Error as _};

use crate::abort::AbortReason;
use crate::control_loop::ControlLoop;
use crate::error::ControlError;
use crate::signals::{ControlOutput, DemodReading};

/// A drive source and an accelerometer used as one rig.
#[derive(Debug)]
pub struct Instruments<D, A> {
    pub drive: D,
    pub accel: A,
}

impl<D: DriveSource, A> DriveSource for Instruments<D, A> {
    type Error = D::Error;
    fn set_frequency_hz(&mut self, freq_hz: f64) -> Result<(), Self::Error> {
        self.drive.set_frequency_hz(freq_hz)
    }
    fn set_amplitude_volts(&mut self, drive_volts: f64) -> Result<(), Self::Error> {
        self.drive.set_amplitude_volts(drive_volts)
    }
    fn set_output(&mut self, on: bool) -> Result<(), Self::Error> {
        self.drive.set_output(on)
    }
    fn max_amplitude_volts(&self) -> f64 {
        self.drive.max_amplitude_volts()
    }
    fn min_amplitude_volts(&self) -> f64 {
        self.drive.min_amplitude_volts()
    }
}

impl<D, A: Accelerometer> Accelerometer for Instruments<D, A> {
    type Error = A::Error;
    fn read_block(&mut self) -> Result<AccelBlock, Self::Error> {
        self.accel.read_block()
    }
    fn sample_rate_hz(&self) -> f64 {
        self.accel.sample_rate_hz()
    }
    fn full_scale_g(&self) -> Option<f64> {
        self.accel.full_scale_g()
    }
}

/// How a [`run_for`] ended.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    /// The loop's last answer.
    pub last: ControlOutput,
    /// Control updates during this run.
    pub updates: u64,
}

/// Sets the drive to 0 V and switches it off; the error says if that failed.
pub fn make_safe<D: DriveSource>(drive: &mut D) -> Result<(), ControlError> {
    let a = drive.set_amplitude_volts(0.0);
    let b = drive.set_output(false);
    match a.err().or(b.err()) {
        None => Ok(()),
        Some(e) => Err(ControlError::DriveNotSafe {
            kind: e.kind(),
            message: e.to_string(),
        }),
    }
}

/// Applies a loop answer to the drive; on an instrument error the loop aborts and the drive is
/// made safe.
fn apply<D: DriveSource>(
    lp: &mut ControlLoop,
    drive: &mut D,
    out: ControlOutput,
) -> Result<ControlOutput, ControlError> {
    if !out.output_on {
        make_safe(drive)?;
        return Ok(out);
    }
    let res = drive
        .set_amplitude_volts(out.drive_volts)
        .and_then(|()| drive.set_output(true));
    match res {
        Ok(()) => Ok(out),
        Err(e) => {
            let out = lp.abort(AbortReason::Instrument {
                kind: e.kind(),
                message: format!("setting the drive to {:.4} V: {e}", out.drive_volts),
            });
            make_safe(drive)?;
            Ok(out)
        }
    }
}

/// Prepares the instruments (frequency, 0 V, limits from the instruments) and starts the loop
/// check at `t_s` (the accelerometer clock's current time).
pub fn start<I: DriveSource + Accelerometer>(
    lp: &mut ControlLoop,
    io: &mut I,
    t_s: f64,
) -> Result<ControlOutput, ControlError> {
    lp.limit_drive_volts(io.max_amplitude_volts());
    lp.set_min_drive_volts(io.min_amplitude_volts());
    if lp.config().full_scale_g.is_none() {
        lp.set_full_scale_g(io.full_scale_g())?;
    }
    let drive = io;
    let prep = drive
        .set_amplitude_volts(0.0)
        .and_then(|()| drive.set_frequency_hz(lp.config().freq_hz));
    if let Err(e) = prep {
        let out = lp.abort(AbortReason::Instrument {
            kind: e.kind(),
            message: format!("preparing the drive: {e}"),
        });
        make_safe(drive)?;
        return Ok(out);
    }
    let out = lp.start(t_s)?;
    apply(lp, drive, out)
}

/// One read–update–apply cycle.
pub fn step<I: DriveSource + Accelerometer>(
    lp: &mut ControlLoop,
    io: &mut I,
) -> Result<ControlOutput, ControlError> {
    let out = match io.read_block() {
        Ok(block) => lp.update(&block),
        Err(e) => {
            use shaker_drivers::ErrorKind;
            match e.kind() {
                // A timeout is a missing update; the loop decides when that aborts.
                ErrorKind::Timeout => lp.report_missing(&e.to_string()),
                kind => lp.abort(AbortReason::Instrument {
                    kind,
                    message: format!("reading the accelerometer: {e}"),
                }),
            }
        }
    };
    apply(lp, io, out)
}

/// One update from a reading the instruments demodulated themselves (a lock-in's R and θ, in
/// g): the reading goes to [`ControlLoop::update_demodulated`] (a timeout is a missed update,
/// any other error an abort) and the answer to the drive, as [`step`] does for a block.
pub fn step_demodulated<D, E>(
    lp: &mut ControlLoop,
    drive: &mut D,
    reading: Result<DemodReading, E>,
) -> Result<ControlOutput, ControlError>
where
    D: DriveSource,
    E: shaker_drivers::Error,
{
    let out = match reading {
        Ok(r) => lp.update_demodulated(&r),
        Err(e) => match e.kind() {
            shaker_drivers::ErrorKind::Timeout => lp.report_missing(&e.to_string()),
            kind => lp.abort(AbortReason::Instrument {
                kind,
                message: format!("reading the lock-in: {e}"),
            }),
        },
    };
    apply(lp, drive, out)
}

/// Runs the loop until `until_s` on the accelerometer's clock (or until it stops), calling
/// `observe` after every step (it may change the loop's target, ramp it down, or look at the
/// instruments). Starting an idle loop is the caller's job ([`start`]).
pub fn run_for<I, F>(
    lp: &mut ControlLoop,
    io: &mut I,
    until_s: f64,
    mut observe: F,
) -> Result<RunOutcome, ControlError>
where
    I: DriveSource + Accelerometer,
    F: FnMut(&ControlOutput, &mut ControlLoop, &mut I),
{
    let first = lp.updates();
    let mut last = None;
    while lp.is_running() {
        let out = step(lp, io)?;
        observe(&out, lp, io);
        let t = out.t_s;
        last = Some(out);
        if t >= until_s - 1e-9 {
            break;
        }
    }
    if !lp.is_running() {
        make_safe(io)?;
    }
    let last = last.unwrap_or_else(|| lp.status());
    Ok(RunOutcome {
        updates: lp.updates() - first,
        last,
    })
}
