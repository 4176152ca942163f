//! Renumbering the beads changes no physics: a layer renumbered every few hundred events
//! follows the unrenumbered one, and speaks of its beads by their original numbers.

use super::*;

/// The small scene's bead count on a plate of its size, shaken hard, with kicks on.
fn gas_scene() -> Scene {
    let mut s = Scene::default();
    s.plate.radius_cm = 3.0;
    s.beads.count = Some(600);
    s.roughness.rate_at_1g_hz = 1.0;
    s
}

/// Every bead is in the cell list of the cell it is in, once; the maps are inverse.
fn assert_consistent(l: &Layer) {
    let mut seen = vec![0u32; l.len()];
    for c in 0..l.n_cells * l.n_cells {
        let (a, b) = l.cells.beads(c);
        for &j in a.iter().chain(b) {
            assert_eq!(l.cell_of[j as usize] as usize, c);
            seen[j as usize] += 1;
        }
    }
    assert!(seen.iter().all(|&k| k == 1));
    for (k, &id) in l.bead_id.iter().enumerate() {
        assert_eq!(l.bead_slot[id as usize] as usize, k);
    }
}

#[test]
fn renumbered_layer_follows_the_same_trajectory() {
    let s = gas_scene();
    let mut plain = Layer::new(&s, 7);
    let mut renumbered = plain.clone();
    assert_eq!(
        plain.next_renumber_at(),
        u64::MAX,
        "small layers are never renumbered"
    );
    for l in [&mut plain, &mut renumbered] {
        l.set_drive(80.0, 2.0);
    }
    let mut steps_with_a_new_order = 0;
    for _ in 0..100 {
        plain.advance(0.005);
        renumbered.advance(0.005);
        let before = renumbered.bead_id.clone();
        renumbered.renumber();
        steps_with_a_new_order += usize::from(renumbered.bead_id != before);
        assert_consistent(&renumbered);
        assert_eq!(plain.events(), renumbered.events());
        assert_eq!(plain.positions_m(), renumbered.positions_m());
        assert_eq!(plain.moving_count(), renumbered.moving_count());
        assert_eq!(
            plain.specific_energy_sum(),
            renumbered.specific_energy_sum()
        );
        for i in [0, 17, 599] {
            assert_eq!(plain.is_moving(i), renumbered.is_moving(i));
            assert_eq!(plain.velocity_m_per_s(i), renumbered.velocity_m_per_s(i));
            assert_eq!(plain.spin_rad_per_s(i), renumbered.spin_rad_per_s(i));
        }
    }
    assert_eq!(renumbered.renumbered, 100);
    assert!(steps_with_a_new_order > 50, "the gas mixes the beads");
    // The drive off and a perturbation by original number: the same bead is kicked.
    for l in [&mut plain, &mut renumbered] {
        l.set_drive(80.0, 0.0);
        l.advance(0.3);
    }
    assert_eq!(
        plain.perturb_near(0.5, -0.5, 0.2),
        renumbered.perturb_near(0.5, -0.5, 0.2)
    );
    plain.advance(0.05);
    renumbered.advance(0.05);
    assert_eq!(plain.positions_m(), renumbered.positions_m());
    assert_eq!(plain.max_overlap_m(), renumbered.max_overlap_m());
}
