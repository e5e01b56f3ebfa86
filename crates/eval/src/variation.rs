//! What varies from kit to kit beyond the scenario's own `[randomize]`
//! table: container sizes and the people walking by.

use kitpick_sim::scenario::PersonSpec;
use kitpick_sim::world::BOARD_THICKNESS;
use kitpick_sim::Scenario;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `base` with the dynamic variation of the kit with `seed`: each
/// container's width and height drawn within its location's clearance, and
/// one or two people crossing the aisle at a random time and speed.
pub fn varied_scenario(base: &Scenario, seed: u64) -> Scenario {
    let mut s = base.clone();
    // A stream of its own, so the variation does not shift the world's draws.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x000E_7A11);
    for r in s.racks.iter_mut() {
        let r = r.get_mut();
        let lw = r.location_width;
        let heights = r.board_heights.clone();
        for c in r.containers.iter_mut() {
            let c = c.get_mut();
            // 6 cm of headroom above the container for the hand.
            let clearance = heights[c.row] - heights[c.row - 1] - BOARD_THICKNESS - 0.06;
            c.size[0] = rng.gen_range(0.20..(lw - 0.08).max(0.21));
            c.size[2] = rng.gen_range(0.15..clearance.clamp(0.16, 0.23));
        }
    }
    let [fx, _] = s.floor.size;
    s.people.clear();
    for _ in 0..rng.gen_range(1..=2) {
        let y = rng.gen_range(0.6..1.4);
        let start = rng.gen_range(0.0..200.0);
        let spec = PersonSpec {
            path: vec![[fx - 0.5, y], [0.6, y]],
            speed: rng.gen_range(0.9..1.5),
            start_s: start,
            end_s: Some(start + rng.gen_range(40.0..120.0)),
        };
        s.people.push(toml::Spanned::new(0..0, spec));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_kit_and_others_differ() {
        let base = Scenario::default_scenario();
        let size = |s: &Scenario| s.racks[0].get_ref().containers[0].get_ref().size;
        let (a, b, c) = (
            varied_scenario(&base, 3),
            varied_scenario(&base, 3),
            varied_scenario(&base, 4),
        );
        assert_eq!(size(&a), size(&b));
        assert_ne!(size(&a), size(&c));
        assert!(!a.people.is_empty() && a.people.len() <= 2);
    }
}
