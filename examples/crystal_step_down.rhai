// Quench, then step Γ down 0.005 g every 30 s until a crystal forms, then perturb at three
// places.
//
//   shaker submit examples/crystal_step_down.rhai
//
// The layer is first melted to a gas above a_c; Γ then comes down in small steps. Stepping
// down uses `ramp` (a slow ramp to the next level), because `set_accel_g` always approaches
// its target from below and would restart from 0 g. "A crystal has formed" is read here as:
// part of the layer has stopped, i.e. the moving fraction fell below CRYSTAL_BELOW. The loop
// also stops at FLOOR_G, so the script is bounded whatever the layer does (the checker runs it
// against a layer that never freezes, too, and would refuse a loop with no floor).

const FREQ_HZ = 80.0;
const MELT_G = 1.10;          // above a_c at 80 Hz: the layer melts by itself
const STEP_G = 0.005;         // each step down
const STEP_S = 30.0;          // time at each level
const FLOOR_G = 0.70;         // never step below this
const CRYSTAL_BELOW = 0.9;    // moving fraction under which part of the layer has frozen

set_freq_hz(FREQ_HZ);
quench();
set_accel_g(MELT_G);
wait_s(60);
record("moving_fraction_melted", observe().moving_fraction);

let accel_g = MELT_G;
let crystal = false;
while !crystal && accel_g - STEP_G >= FLOOR_G {
    accel_g -= STEP_G;
    ramp(#{ to_g: accel_g, rate_g_per_s: 0.01 });
    wait_s(STEP_S);
    crystal = observe().moving_fraction < CRYSTAL_BELOW;
}
record("crystal_formed", crystal);
record("crystal_at_g", accel_g);

// Kick the layer at three places across the plate, watching the response to each.
for at in [[-8.0, 0.0], [0.0, 0.0], [8.0, 0.0]] {
    perturb(#{ x_cm: at[0], y_cm: at[1], speed_m_per_s: 0.5 });
    wait_s(10);
    record("moving_fraction_after_kick", observe().moving_fraction);
}
