// Follow the hysteretic band a_l–a_c up in frequency and stop where it closes (f_t, the
// subcritical-to-supercritical transition, ≈ 120 Hz in the paper).
//
//   shaker submit examples/band_closing.rhai
//
// At each frequency a_c is searched first; a_l lies below it, so its search range is cut at
// the top of a_c's 95 % interval. The scan stops at the first frequency where the band is
// narrower than the searches can resolve, instead of scanning a fixed list.

const A_C_RANGE_G = [0.80, 1.10];
const A_L_FLOOR_G = 0.70;
const RESOLVED_G = 0.01;      // bands narrower than this are closed

let closed_at_hz = ();
for freq_hz in [60.0, 80.0, 100.0, 120.0, 140.0] {
    let a_c = find_a_c(#{ freq_hz: freq_hz, lo_g: A_C_RANGE_G[0], hi_g: A_C_RANGE_G[1] });
    let a_l_top_g = a_c.ci95_g[1];
    if a_l_top_g < A_L_FLOOR_G + 0.05 { a_l_top_g = A_L_FLOOR_G + 0.05; }
    let a_l = find_a_l(#{ freq_hz: freq_hz, lo_g: A_L_FLOOR_G, hi_g: a_l_top_g });
    let band_g = a_c.estimate_g - a_l.estimate_g;
    record("band", #{ freq_hz: freq_hz, a_l_g: a_l.estimate_g, a_c_g: a_c.estimate_g,
                      band_g: band_g, trials: a_l.trials + a_c.trials });
    if band_g < RESOLVED_G {
        closed_at_hz = freq_hz;
        break;
    }
}
record("f_t_hz", closed_at_hz);
