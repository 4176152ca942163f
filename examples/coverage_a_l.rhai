// For each coverage, repeat the a_l search five times: how reproducible is a_l, and does it
// depend on coverage? (The paper: a_l and a_c change by less than 5 % from c = 0.50 to 0.25.)
//
//   shaker submit examples/coverage_a_l.rhai
//
// Each search is the adaptive Psi search of the hysteresis scan (quench, Γ from below, kick,
// does the gas persist 60 s?), run until its 95 % interval is ≤ 0.01 g. On the simulator,
// set_coverage rebuilds the layer; in the lab it needs an operator.

const FREQ_HZ = 80.0;
const REPEATS = 5;

for coverage in [0.25, 0.50] {
    set_coverage(coverage);
    let estimates = [];
    for repeat in 0..REPEATS {
        let a_l = find_a_l(#{ freq_hz: FREQ_HZ, lo_g: 0.80, hi_g: 1.00 });
        estimates.push(a_l.estimate_g);
        record("a_l", #{ coverage: coverage, repeat: repeat, estimate_g: a_l.estimate_g,
                         ci95_g: a_l.ci95_g, trials: a_l.trials });
    }
    // Mean and spread of the repeats.
    let mean_g = 0.0;
    for e in estimates { mean_g += e; }
    mean_g /= estimates.len();
    let sum_sq_g2 = 0.0;
    for e in estimates { sum_sq_g2 += (e - mean_g) * (e - mean_g); }
    let sd_g = (sum_sq_g2 / (estimates.len() - 1)).sqrt();
    record("a_l_summary", #{ coverage: coverage, mean_g: mean_g, sd_g: sd_g });
}
