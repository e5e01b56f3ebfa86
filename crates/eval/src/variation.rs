//! What varies from kit to kit beyond the scenario's own `[randomize]`
//! table: container sizes and the people walking by; in the hard tier also
//! locations filled by their containers and people at the racks.

use kitpick_sim::scenario::{PersonSpec, RackSpec};
use kitpick_sim::world::{BOARD_THICKNESS, STRIP_BELOW};
use kitpick_sim::{Scenario, Tier};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `base` with the dynamic variation of the kit with `seed`: each
/// container's width and height drawn within its location's clearance, and
/// one or two people crossing the aisle at a random time and speed. In the
/// hard tier ([`kitpick_sim::HardWorld`]) containers fill their locations
/// (`fill_locations`) and people stand beside the racks, squeeze between
/// robot and rack and crouch at them (`people_near_racks`).
pub fn varied_scenario(base: &Scenario, seed: u64) -> Scenario {
    let mut s = base.clone();
    // A stream of its own, so the variation does not shift the world's draws.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x000E_7A11);
    let hard = (s.randomize.tier == Tier::Hard).then(|| s.randomize.hard.clone());
    let trolley_pitch = s.trolley.get_ref().slot_pitch[0];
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
            if let Some(h) = hard.as_ref().filter(|h| h.fill_locations) {
                // Different sizes side by side: as wide as the location
                // allows less the gap, and 3 cm narrower than the trolley
                // slot pitch (a container that does not fit its trolley slot
                // with room to set it down is not kitted on that trolley);
                // from 12 cm up to what leaves the hand room under the shelf
                // front strip above (the jaw 4.5 cm over the lip, the 4 cm
                // lift, 2 cm spare).
                let widest = (lw - h.min_gap).min(trolley_pitch - 0.03);
                let opening = heights[c.row] - STRIP_BELOW - heights[c.row - 1];
                c.size[0] = rng.gen_range(0.20..widest.max(0.21));
                c.size[2] = rng.gen_range(0.12..(opening - 0.105).max(0.13));
            }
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
            crouching: false,
        };
        s.people.push(toml::Spanned::new(0..0, spec));
    }
    if hard.is_some_and(|h| h.people_near_racks) {
        let floor = s.floor.size;
        let near: Vec<PersonSpec> = s
            .racks
            .iter()
            .flat_map(|r| people_at_rack(r.get_ref(), floor, &mut rng))
            .collect();
        s.people
            .extend(near.into_iter().map(|p| toml::Spanned::new(0..0, p)));
    }
    s
}

/// People at one rack during a kit (hard tier): each of three kinds with
/// its own chance, at a random time within the first 250 s (a kit's
/// picks take about 300 s):
/// - someone standing 0.3–0.9 m beside the rack's end, 10–40 s (a picker
///   at the next bay);
/// - someone squeezing along the rack front, 0.15–0.3 m from it, between
///   the rack and the robot (whose nose is 0.45 m from the rack when it
///   stands 1 m in front: a body 0.12 m deep passes it with 3–18 cm to
///   spare; the simulator does not stop them for the robot);
/// - someone crouching 0.3–0.6 m in front of a location, 15–45 s.
fn people_at_rack(r: &RackSpec, floor: [f64; 2], rng: &mut ChaCha8Rng) -> Vec<PersonSpec> {
    let yaw = r.yaw_deg.to_radians();
    let half_w = r.columns as f64 * r.location_width / 2.0;
    // Rack frame (x right, y into the rack) to world, kept on the floor.
    let world = |x: f64, y: f64| {
        let (s, c) = yaw.sin_cos();
        [
            (r.position[0] + c * x - s * y).clamp(0.2, floor[0] - 0.2),
            (r.position[1] + s * x + c * y).clamp(0.2, floor[1] - 0.2),
        ]
    };
    let still = |at: [f64; 2], start: f64, stay: f64, crouching: bool| PersonSpec {
        path: vec![at, [at[0] + 1e-3, at[1]]],
        speed: 1e-3,
        start_s: start,
        end_s: Some(start + stay),
        crouching,
    };
    let mut out = Vec::new();
    if rng.gen_bool(0.5) {
        let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
        let at = world(
            side * (half_w + rng.gen_range(0.3..0.9)),
            -rng.gen_range(0.2..0.8),
        );
        let start = rng.gen_range(0.0..250.0);
        out.push(still(at, start, rng.gen_range(10.0..40.0), false));
    }
    if rng.gen_bool(0.5) {
        let y = -rng.gen_range(0.15..0.3);
        let reach = half_w + 1.5;
        let (a, b) = if rng.gen_bool(0.5) {
            (world(-reach, y), world(reach, y))
        } else {
            (world(reach, y), world(-reach, y))
        };
        let speed = rng.gen_range(0.6..1.2);
        let start = rng.gen_range(0.0..250.0);
        let crossing = (b[0] - a[0]).hypot(b[1] - a[1]) / speed;
        out.push(PersonSpec {
            path: vec![a, b],
            speed,
            start_s: start,
            end_s: Some(start + crossing),
            crouching: false,
        });
    }
    if rng.gen_bool(0.3) {
        let column = rng.gen_range(1..=r.columns);
        let x = (column as f64 - 0.5) * r.location_width - half_w;
        let at = world(x, -rng.gen_range(0.3..0.6));
        let start = rng.gen_range(0.0..250.0);
        out.push(still(at, start, rng.gen_range(15.0..45.0), true));
    }
    out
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

    #[test]
    fn hard_kits_fill_their_locations_and_bring_people_to_the_rack() {
        let mut base = Scenario::default_scenario();
        base.randomize.tier = Tier::Hard;
        let lw = base.racks[0].get_ref().location_width;
        let (mut widest, mut near, mut crouching) = (0.0f64, 0, 0);
        for seed in 0..40 {
            let s = varied_scenario(&base, seed);
            for c in &s.racks[0].get_ref().containers {
                widest = widest.max(c.get_ref().size[0]);
            }
            // The nominal walkers cross the aisle at y 0.6–1.4; the rack front is at y 3.2.
            near += s
                .people
                .iter()
                .filter(|p| p.get_ref().path[0][1] > 2.0)
                .count();
            crouching += s.people.iter().filter(|p| p.get_ref().crouching).count();
        }
        let pitch = base.trolley.get_ref().slot_pitch[0];
        let most = (lw - base.randomize.hard.min_gap).min(pitch - 0.03);
        assert!(widest > most - 0.01 && widest <= most);
        assert!(
            near > 20 && crouching > 3,
            "{near} near the rack, {crouching} crouching"
        );
        // Switched off: only the nominal walkers.
        base.randomize.hard.people_near_racks = false;
        assert!(varied_scenario(&base, 5).people.len() <= 2);
    }
}
