use super::oracle::Oracle;
use super::*;
use proptest::prelude::*;

fn small_config() -> PsiConfig {
    PsiConfig::over([0.80, 1.00])
}

#[test]
fn psi_finds_a_known_threshold_with_calibrated_intervals() {
    // θ = 0.913 g (off-grid), w = 2 mg, lapse 1 %: 20 seeded runs.
    let theta = 0.9134;
    let mut covered = 0;
    let mut converged = 0;
    let mut total_trials = 0;
    for seed in 0..20 {
        let mut o = Oracle::new(theta, 0.002, 0.01, seed);
        let mut s = PsiSearch::new(small_config()).unwrap();
        let e = run_to_end(&mut s, |a| o.trial(a));
        eprintln!(
            "seed {seed}: {} trials, {:.4} [{:.4}, {:.4}]",
            e.trials, e.estimate, e.ci95[0], e.ci95[1]
        );
        if e.converged {
            converged += 1;
            assert!(e.ci95[1] - e.ci95[0] <= 0.01 + 1e-12);
        } else {
            // Only the trial cap stops an unconverged search.
            assert_eq!(e.trials, 40);
        }
        assert!((e.estimate - theta).abs() < 0.01, "seed {seed}: {e:?}");
        if e.ci95[0] <= theta && theta <= e.ci95[1] {
            covered += 1;
        }
        total_trials += e.trials;
    }
    // A calibrated 95 % interval covers the truth in 19 of 20 runs on average;
    // P(≤ 16 of 20) = 1.6 % for a calibrated one, so 17 is the bar.
    assert!(covered >= 17, "covered {covered}/20");
    // A run of unlucky lapses can hold a run at the cap; most runs converge.
    assert!(converged >= 18, "converged {converged}/20");
    // Bisection from 0.2 g to 0.01 g needs 5 decisions; with noise the Psi search needs
    // more than 5 but far fewer than the 40-trial cap.
    let mean = total_trials as f64 / 20.0;
    assert!((5.0..25.0).contains(&mean), "mean trials {mean}");
}

#[test]
fn psi_marks_a_threshold_outside_its_range() {
    let mut o = Oracle::new(1.05, 0.002, 0.0, 1);
    let mut s = PsiSearch::new(small_config()).unwrap();
    let e = run_to_end(&mut s, |a| o.trial(a));
    assert!(e.at_range_edge, "{e:?}");
    assert!(e.ci95[1] > 0.99);
}

#[test]
fn joint_entropy_variant_also_converges() {
    let mut o = Oracle::new(0.87, 0.002, 0.01, 9);
    let cfg = PsiConfig {
        entropy_of: EntropyOf::Joint,
        ..small_config()
    };
    let mut s = PsiSearch::new(cfg).unwrap();
    let e = run_to_end(&mut s, |a| o.trial(a));
    assert!(e.converged && (e.estimate - 0.87).abs() < 0.01, "{e:?}");
}

/// The trials as the journal keeps them: one JSON line each, read back.
fn through_json(trials: &[Trial]) -> Vec<Trial> {
    let text: String = trials
        .iter()
        .map(|t| serde_json::to_string(t).unwrap() + "\n")
        .collect();
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Bits of a search's state that a resumed search must reproduce.
fn posterior_bits(s: &PsiSearch) -> Vec<u64> {
    s.posterior().iter().map(|p| p.to_bits()).collect()
}

#[test]
fn search_resumed_from_journaled_trials_continues_bit_for_bit() {
    // A search runs 7 trials; a restarted daemon has only their JSON lines. Resumed from
    // those, it must place the remaining trials where the uninterrupted search does and end
    // with the same estimate, bit for bit.
    let mut o = Oracle::new(0.9, 0.003, 0.02, 4);
    let mut running = PsiSearch::new(small_config()).unwrap();
    for _ in 0..7 {
        let a = running.next_accel_g().unwrap();
        running.record(Trial {
            accel_g: a,
            positive: o.trial(a),
        });
    }
    let journaled = through_json(running.trials());
    let mut resumed = PsiSearch::resume(small_config(), &journaled).unwrap();
    assert_eq!(posterior_bits(&resumed), posterior_bits(&running));
    // Both go on against the same oracle draws.
    let mut o2 = Oracle::new(0.9, 0.003, 0.02, 5);
    let mut o3 = Oracle::new(0.9, 0.003, 0.02, 5);
    let e_running = run_to_end(&mut running, |a| o2.trial(a));
    let e_resumed = run_to_end(&mut resumed, |a| o3.trial(a));
    assert_eq!(e_resumed, e_running);
    assert!(e_running.trials > 7, "{e_running:?}");
    // The comparison has power: one outcome flipped in the journal moves the posterior.
    let mut flipped = journaled.clone();
    flipped[3].positive = !flipped[3].positive;
    let wrong = PsiSearch::resume(small_config(), &flipped).unwrap();
    assert_ne!(
        posterior_bits(&wrong),
        posterior_bits(&PsiSearch::resume(small_config(), &journaled).unwrap())
    );
}

#[test]
fn a_round_of_one_is_the_sequential_search() {
    let mut o = Oracle::new(0.9, 0.003, 0.02, 2);
    let mut s = PsiSearch::new(small_config()).unwrap();
    for _ in 0..6 {
        let round = s.next_round_g(1);
        assert_eq!(round, vec![s.next_accel_g().unwrap()]);
        s.record(Trial {
            accel_g: round[0],
            positive: o.trial(round[0]),
        });
    }
}

#[test]
fn a_round_spreads_over_the_posterior_and_respects_the_cap() {
    let s = PsiSearch::new(small_config()).unwrap();
    // Uniform prior over [0.80, 1.00]: the 1/4, 2/4, 3/4 quantiles, on the 2 mg stimulus grid.
    let r = s.next_round_g(3);
    assert_eq!(r.len(), 3);
    for (a, want) in r.iter().zip([0.85, 0.90, 0.95]) {
        assert!((a - want).abs() <= 0.001 + 1e-12, "{r:?}");
    }
    let cfg = PsiConfig {
        max_trials: 10,
        ..small_config()
    };
    let mut s = PsiSearch::new(cfg).unwrap();
    let mut o = Oracle::new(0.9, 0.003, 0.02, 3);
    let (e, rounds) = run_rounds_to_end(&mut s, 8, |a| o.trial(a));
    // 8 + 2 trials: the second round is cut to the two the cap leaves.
    assert_eq!((e.trials, rounds), (10, 2));
}

#[test]
fn batched_psi_finds_a_known_threshold_in_few_rounds() {
    // θ = 0.9134 g, w = 2 mg, lapse 1 %: rounds of 8 against the sequential search.
    let theta = 0.9134;
    let (mut seq_trials, mut rounds8, mut covered) = (0, 0, 0);
    for seed in 0..10 {
        let cfg = PsiConfig {
            max_trials: 200,
            ..small_config()
        };
        let mut o = Oracle::new(theta, 0.002, 0.01, seed);
        let mut s = PsiSearch::new(cfg.clone()).unwrap();
        let (e, r) = run_rounds_to_end(&mut s, 8, |a| o.trial(a));
        assert!(e.converged, "seed {seed}: {e:?}");
        assert!((e.estimate - theta).abs() < 0.01, "seed {seed}: {e:?}");
        if e.ci95[0] <= theta && theta <= e.ci95[1] {
            covered += 1;
        }
        rounds8 += r;
        let mut o = Oracle::new(theta, 0.002, 0.01, seed);
        let mut s = PsiSearch::new(cfg).unwrap();
        seq_trials += run_to_end(&mut s, |a| o.trial(a)).trials;
    }
    // P(≤ 7 of 10 covered) = 1.2 % for a calibrated 95 % interval.
    assert!(covered >= 8, "covered {covered}/10");
    // Rounds of 8 need far fewer rounds than the sequential search needs trials.
    assert!(
        2 * rounds8 < seq_trials,
        "{rounds8} rounds vs {seq_trials} trials"
    );
}

#[test]
fn bisection_on_a_sharp_threshold_takes_log2_steps() {
    let cfg = BisectionConfig {
        range_g: [0.8, 1.0],
        repeats: 3,
        width_g: 0.01,
    };
    let mut b = Bisection::new(cfg.clone()).unwrap();
    let mut o = Oracle::new(0.9234, 0.0, 0.0, 0);
    let e = run_to_end(&mut b, |a| o.trial(a));
    // 0.2 → 0.00625 g in 5 halvings; a noiseless majority of 3 is decided after 2 trials.
    assert_eq!(e.trials, 10);
    assert!(e.ci95[0] <= 0.9234 && 0.9234 <= e.ci95[1]);
    let r = Bisection::resume(cfg, &e.trial_log).unwrap();
    assert_eq!(r.estimate(), e);
}

#[test]
fn bad_settings_are_refused() {
    assert!(PsiSearch::new(PsiConfig::over([1.0, 0.9])).is_err());
    let cfg = PsiConfig {
        lapses: vec![0.7],
        ..small_config()
    };
    assert!(PsiSearch::new(cfg).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn resume_from_json_lines_reproduces_any_trial_list(
        trials in proptest::collection::vec((0.7f64..1.1, any::<bool>()), 0..12)
    ) {
        // Any Γ (not only grid points: a ramp's crossing, a hand-edited journal) must come
        // back from its JSON line as the same f64, or the resumed posterior drifts.
        let cfg = PsiConfig { grid_step_g: 0.004, ..PsiConfig::over([0.8, 1.0]) };
        let trials: Vec<Trial> =
            trials.into_iter().map(|(a, p)| Trial { accel_g: a, positive: p }).collect();
        let mut s = PsiSearch::new(cfg.clone()).unwrap();
        for t in &trials { s.record(*t); }
        let journaled = through_json(&trials);
        for (j, t) in journaled.iter().zip(&trials) {
            prop_assert_eq!(j.accel_g.to_bits(), t.accel_g.to_bits());
        }
        let r = PsiSearch::resume(cfg, &journaled).unwrap();
        prop_assert_eq!(posterior_bits(&r), posterior_bits(&s));
        prop_assert_eq!(r.next_accel_g(), s.next_accel_g());
        let sum: f64 = r.posterior().iter().sum();
        prop_assert!((sum - 1.0).abs() < 1e-9);
    }
}
