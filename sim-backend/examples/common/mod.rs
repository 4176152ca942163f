//! The timed-step loop the layer probes share.

use std::time::Instant;

use shaker_sim::layer::{Layer, StallError};

/// Simulated time of one timed step (s).
pub const STEP_S: f64 = 0.5;

/// CPU time of the calling thread (s): what a step costs on a loaded machine, where wall time
/// also counts the other processes.
pub fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec for the call to fill.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + 1e-9 * ts.tv_nsec as f64
}

/// Advances `l` by `steps` steps of [`STEP_S`], timing each (wall and thread CPU time), and
/// prints a line per step with `extra(l)` appended; then the totals line (with the CPU time).
/// Returns the events and wall seconds of the steps.
pub fn timed_steps(
    l: &mut Layer,
    steps: usize,
    mut extra: impl FnMut(&Layer) -> String,
) -> Result<(u64, f64), StallError> {
    let (mut events, mut wall) = (0u64, 0.0f64);
    let cpu0 = thread_cpu_s();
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
    let cpu = thread_cpu_s() - cpu0;
    println!(
        "cpu: {events} events in {cpu:.3} s thread CPU: {:.3e} events/s",
        events as f64 / cpu
    );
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
