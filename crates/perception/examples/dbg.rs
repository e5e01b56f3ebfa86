//! Development aid: locate in one simulated scene, write the debug picture and
//! print the error. Usage: dbg SEED [ideal] [nostrap]
use kitpick_geometry::{orientation_error, translation_error};
use kitpick_perception::{debug, locate, LocateConfig};
use kitpick_sim::{ShelfScene, ShelfSceneConfig};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let ideal = args.iter().any(|a| a == "ideal");
    let nostrap = args.iter().any(|a| a == "nostrap");
    let cfg = ShelfSceneConfig {
        ideal,
        strap_probability: if nostrap { 0.0 } else { 0.25 },
        ..Default::default()
    };
    let s = ShelfScene::generate(seed, &cfg);
    let f = s.render();
    let loc = locate(&f.cloud, s.up_in_camera(), &LocateConfig::default()).unwrap();
    debug::render(&loc).save("/tmp/dbg.png").unwrap();
    match &loc.container {
        Some(c) => {
            let t = s.t_camera_grasp();
            println!(
                "err {:.2} mm {:.3} deg w {:.3}/{:.3} conf {:.2}",
                translation_error(&t, &c.t_camera_grasp) * 1e3,
                orientation_error(&t, &c.t_camera_grasp).to_degrees(),
                c.width,
                s.target_size.0,
                c.confidence
            );
            for (k, side) in c.front2d.edge_samples.iter().enumerate() {
                println!("side {k}: {} samples", side.len());
            }
        }
        None => println!("none: {:?}", loc.reason),
    }
    for (k, p) in loc.planes.iter().enumerate() {
        let mut h = std::collections::BTreeMap::new();
        for (i, &cs) in loc.cell_surface.iter().enumerate() {
            if cs == k as u32 {
                *h.entry(f.labels[i]).or_insert(0) += 1;
            }
        }
        print!("{h:?} ");
        println!(
            "{:?} {} n=({:.3},{:.3},{:.3}) d={:.3} w={:.3} h={:.3}",
            p.role, p.inliers, p.normal.x, p.normal.y, p.normal.z, p.d, p.width, p.height
        );
    }
}
