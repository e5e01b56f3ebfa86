//! Accuracy over a fixed set of seeded simulator scenes (the targets:
//! mean grasp error ≤ 3 mm and ≤ 0.5°, none beyond 10 mm or 3°).

use kitpick_geometry::{orientation_error, translation_error};
use kitpick_perception::{locate, LocateConfig};
use kitpick_sim::{ShelfScene, ShelfSceneConfig};

struct Stats {
    t: Vec<f64>,
    r: Vec<f64>,
    misses: Vec<u64>,
}

fn run(seeds: std::ops::Range<u64>, cfg: &ShelfSceneConfig) -> Stats {
    let lcfg = LocateConfig::default();
    let mut st = Stats {
        t: vec![],
        r: vec![],
        misses: vec![],
    };
    for seed in seeds {
        let scene = ShelfScene::generate(seed, cfg);
        let frame = scene.render();
        let loc = locate(&frame.cloud, scene.up_in_camera(), &lcfg).unwrap();
        match loc.container {
            Some(c) => {
                let truth = scene.t_camera_grasp();
                let (te, re) = (
                    translation_error(&truth, &c.t_camera_grasp),
                    orientation_error(&truth, &c.t_camera_grasp),
                );
                if te > 0.006 || re > 1f64.to_radians() {
                    let d = c.t_camera_grasp.translation.vector - truth.translation.vector;
                    eprintln!("seed {seed}: {:.1} mm {:.2}° d=({:.1},{:.1},{:.1}) mm strap={} conf={:.2} w={:.3}/{:.3}", te * 1e3, re.to_degrees(), d.x*1e3, d.y*1e3, d.z*1e3, scene.has_strap, c.confidence, c.width, scene.target_size.0);
                }
                st.t.push(te);
                st.r.push(re);
            }
            None => {
                eprintln!("seed {seed}: no container: {:?}", loc.reason);
                st.misses.push(seed)
            }
        }
    }
    st
}

fn summary(name: &str, s: &Stats) -> (f64, f64, f64, f64) {
    let n = s.t.len().max(1) as f64;
    let mt = s.t.iter().sum::<f64>() / n;
    let mr = s.r.iter().sum::<f64>() / n;
    let xt = s.t.iter().cloned().fold(0.0, f64::max);
    let xr = s.r.iter().cloned().fold(0.0, f64::max);
    println!(
        "{name}: {} scenes, {} found, mean {:.2} mm / {:.3}°, max {:.2} mm / {:.3}°",
        s.t.len() + s.misses.len(),
        s.t.len(),
        mt * 1e3,
        mr.to_degrees(),
        xt * 1e3,
        xr.to_degrees()
    );
    (mt, mr, xt, xr)
}

#[test]
fn hand_tof_scenes_meet_the_targets() {
    let s = run(0..200, &ShelfSceneConfig::default());
    let (mt, mr, xt, xr) = summary("hand ToF σ=2mm", &s);
    assert!(s.misses.is_empty(), "missed seeds {:?}", s.misses);
    assert!(
        mt <= 0.003 && mr <= 0.5f64.to_radians(),
        "mean error too large"
    );
    assert!(
        xt <= 0.010 && xr <= 3f64.to_radians(),
        "an answer is off by more than 10 mm or 3°"
    );
}

#[test]
fn ideal_sensor_has_no_bias() {
    let s = run(
        0..100,
        &ShelfSceneConfig {
            ideal: true,
            strap_probability: 0.0,
            ..ShelfSceneConfig::default()
        },
    );
    let (mt, mr, _, _) = summary("ideal sensor", &s);
    assert!(s.misses.is_empty());
    assert!(mt <= 0.0015 && mr <= 0.1f64.to_radians());
}

fn within_10mm_3deg(s: &Stats) -> f64 {
    let ok =
        s.t.iter()
            .zip(&s.r)
            .filter(|(t, r)| **t <= 0.010 && **r <= 3f64.to_radians())
            .count();
    ok as f64 / (s.t.len() + s.misses.len()) as f64
}

/// σ = 3 mm at 0.4 m (the noisy end of the range): the mean target
/// holds only loosely and a few scenes (neighbour merged into the front,
/// strap splitting it) are off by more than 10 mm; this guards what we
/// reach so a change cannot make it worse unnoticed.
#[test]
fn noisier_tof_sigma_3mm() {
    let s = run(
        1000..1150,
        &ShelfSceneConfig {
            sigma_at_0_4: Some(0.003),
            ..ShelfSceneConfig::default()
        },
    );
    let (mt, mr, _, _) = summary("hand ToF σ=3mm", &s);
    let frac = within_10mm_3deg(&s);
    println!("σ=3mm: {:.1} % within 10 mm / 3°", frac * 100.0);
    assert!(s.misses.is_empty(), "missed seeds {:?}", s.misses);
    assert!(mt <= 0.0035 && mr <= 0.5f64.to_radians());
    assert!(frac >= 0.96);
}

#[test]
fn vga_camera() {
    let s = run(
        2000..2040,
        &ShelfSceneConfig {
            vga: true,
            ..ShelfSceneConfig::default()
        },
    );
    let (mt, mr, _, _) = summary("640x480 σ=1.5mm", &s);
    let frac = within_10mm_3deg(&s);
    println!("640x480: {:.1} % within 10 mm / 3°", frac * 100.0);
    assert!(s.misses.is_empty(), "missed seeds {:?}", s.misses);
    assert!(mt <= 0.003 && mr <= 0.5f64.to_radians());
    assert!(frac >= 0.95);
}

/// The shelf front (the study's "nearest vertical plane") is recognised, and
/// what carries that role is the shelf front in the simulator's truth.
#[test]
fn shelf_front_role_matches_ground_truth() {
    use kitpick_perception::Role;
    use kitpick_sim::ObjectKind;
    let (mut ok, n) = (0, 60);
    for seed in 500..500 + n {
        let scene = ShelfScene::generate(seed, &ShelfSceneConfig::default());
        let frame = scene.render();
        let loc = locate(&frame.cloud, scene.up_in_camera(), &LocateConfig::default()).unwrap();
        let (mut shelf_cells, mut right) = (0usize, 0usize);
        for (i, &s) in loc.cell_surface.iter().enumerate() {
            if (s as usize) < loc.planes.len() && loc.planes[s as usize].role == Role::ShelfFront {
                shelf_cells += 1;
                let kind = scene
                    .scene
                    .objects
                    .get(frame.labels[i] as usize)
                    .map(|o| o.kind);
                right += (kind == Some(ObjectKind::ShelfFront)) as usize;
            }
        }
        if shelf_cells > 0 && right * 10 >= shelf_cells * 8 {
            ok += 1;
        }
    }
    println!("shelf front recognised (≥ 80 % pure) in {ok}/{n} scenes");
    assert!(ok * 10 >= n * 9, "{ok}/{n}");
}
