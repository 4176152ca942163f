//! The timed-step loop the layer probes share.

use std::time::Instant;

use shaker_sim::layer::{Layer, StallError};

/// Simulated time of one timed step (s).
pub const STEP_S: f64 = 0.5;

/// Advances `l` by `steps` steps of [`STEP_S`], timing each, and prints a line per step with
/// `extra(l)` appended; then the totals line. Returns the events and wall seconds of the steps.
pub fn timed_steps(
    l: &mut Layer,
    steps: usize,
    mut extra: impl FnMut(&Layer) -> String,
) -> Result<(u64, f64), StallError> {
    let (mut events, mut wall) = (0u64, 0.0f64);
    for _ in 0..steps {
        let e = l.events();
        let t0 = Instant::now();
        l.try_advance(STEP_S)?;
        let dt = t0.elapsed().as_secs_f64();
        let de = l.events() - e;
        (events, wall) = (events + de, wall + dt);
        println!(
            "t={:.1} s: {} events ({:.0} per simulated s), {:.3} s wall ({:.3e} events/s), {}",
            l.time_s(),
            de,
            de as f64 / STEP_S,
            dt,
            de as f64 / dt,
            extra(l)
        );
    }
    Ok((events, wall))
}

/// The totals line of [`timed_steps`].
pub fn print_total(events: u64, wall: f64, steps: usize) {
    println!(
        "total: {events} events in {wall:.3} s wall: {:.3e} events/s, {:.3} s wall per simulated s",
        events as f64 / wall,
        wall / (STEP_S * steps as f64)
    );
}
