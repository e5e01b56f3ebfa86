//! The `locate` benchmark: the container localization pipeline's time, per
//! stage, on groups of clouds, and its error where the truth is known.

use crate::{in_pool, median, shared_data_dir, BenchError, Source, Spread, Timing};
use kitpick_cloud::{is_finite, read_cloud, PointCloud};
use kitpick_geometry::{orientation_error, pose_from_axes, translation_error, Pose, Vec3};
use kitpick_perception::{LocateConfig, Locator};
use kitpick_sim::{ShelfScene, ShelfSceneConfig};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One cloud to localize in.
#[derive(Debug, Clone)]
pub struct Case {
    /// Group it is reported in.
    pub group: String,
    /// Its name (seed or file).
    pub name: String,
    /// The cloud, camera optical frame.
    pub cloud: PointCloud,
    /// Gravity up in the cloud's frame.
    pub up: Vec3,
    /// The true grasp pose in the camera frame, when known.
    pub truth: Option<Pose>,
}

/// The clouds of `source`. `count` is the number of simulated scenes per
/// simulated group (the seeds 1..=count).
pub fn cases(source: &Source, count: u64) -> Result<Vec<Case>, BenchError> {
    match source {
        Source::Sim => Ok(sim_cases(count)),
        Source::Shared => shared_cases(),
        Source::File(p) => {
            let cloud = read_cloud(p).map_err(|e| BenchError::file(p, e))?;
            let (up, truth) = match truth_of(p)? {
                Some((up, t)) => (up, Some(t)),
                None => (Vec3::new(0.0, -1.0, 0.0), None),
            };
            // Files of one folder are reported together, per pixel grid.
            let dir = p
                .parent()
                .map_or(String::new(), |d| d.display().to_string());
            let group = if cloud.is_organized() {
                format!("{dir} {}x{}", cloud.width, cloud.height)
            } else {
                // Two significant figures of the size tell the sensors apart.
                let k = cloud.len() as f64 / 1e3;
                let mag = 10f64.powf(k.log10().floor() - 1.0).max(1.0);
                format!("{dir} unorganized ~{:.0}k points", (k / mag).round() * mag)
            };
            Ok(vec![Case {
                group,
                name: p.display().to_string(),
                cloud,
                up,
                truth,
            }])
        }
    }
}

/// The sidecar `NAME.truth.json` of `NAME.pcd` (as `bench/make_clouds.py`
/// writes it), if there is one: gravity up and the true grasp pose, camera frame.
pub fn truth_of(cloud: &Path) -> Result<Option<(Vec3, Pose)>, BenchError> {
    let path = cloud.with_extension("truth.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(None);
    };
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| BenchError::file(&path, e))?;
    let vec = |k: &str| -> Result<Vec3, BenchError> {
        let a = v[k]
            .as_array()
            .filter(|a| a.len() == 3)
            .and_then(|a| a.iter().map(|x| x.as_f64()).collect::<Option<Vec<f64>>>())
            .ok_or_else(|| BenchError::file(&path, format!("\"{k}\" must be 3 numbers")))?;
        Ok(Vec3::new(a[0], a[1], a[2]))
    };
    let (up, p, x, z) = (
        vec("up")?,
        vec("grasp_position")?,
        vec("grasp_x")?,
        vec("grasp_z")?,
    );
    Ok(Some((up, pose_from_axes(x, z.cross(&x), z, p))))
}

/// The finite points of an organized cloud, in a seeded-free but scrambled
/// order (a stride walk), as a sensor without a pixel grid delivers them.
pub fn unorganize(cloud: &PointCloud) -> PointCloud {
    let pts: Vec<[f32; 3]> = cloud.points.iter().copied().filter(is_finite).collect();
    let n = pts.len();
    // A stride coprime to n visits every point once, far from grid order.
    let mut stride = (n as f64 * 0.618) as usize | 1;
    while n > 1 && gcd(stride, n) != 1 {
        stride += 2;
    }
    let out = (0..n).map(|i| pts[(i * stride) % n.max(1)]).collect();
    PointCloud::unorganized(out)
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

fn sim_cases(count: u64) -> Vec<Case> {
    let mut out = Vec::new();
    for (group, vga) in [("sim ToF 224x171", false), ("sim VGA 640x480", true)] {
        let cfg = ShelfSceneConfig {
            vga,
            ..ShelfSceneConfig::default()
        };
        for seed in 1..=count {
            let scene = ShelfScene::generate(seed, &cfg);
            let cloud = scene.render().cloud;
            let case = Case {
                group: group.into(),
                name: format!("seed {seed}"),
                cloud,
                up: scene.up_in_camera(),
                truth: Some(scene.t_camera_grasp()),
            };
            if !vga {
                out.push(Case {
                    group: "sim ToF unorganized".into(),
                    cloud: unorganize(&case.cloud),
                    ..case.clone()
                });
            }
            out.push(case);
        }
    }
    // Grouped for the report: each group's cases together.
    out.sort_by(|a, b| a.group.cmp(&b.group));
    out
}

fn shared_cases() -> Result<Vec<Case>, BenchError> {
    let dir = shared_data_dir().join("pointclouds");
    let pcl = dir.join("pcl");
    let rd = std::fs::read_dir(&pcl).map_err(|_| BenchError::NoSharedData(dir.clone()))?;
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "pcd"))
        .collect();
    files.push(dir.join("open3d_testdata/fragment.pcd"));
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let cloud = read_cloud(&p).map_err(|e| BenchError::file(&p, e))?;
            let name = p.strip_prefix(&dir).unwrap_or(&p).display().to_string();
            Ok(Case {
                group: format!("shared {name}"),
                name,
                cloud,
                up: Vec3::new(0.0, -1.0, 0.0),
                truth: None,
            })
        })
        .collect()
}

/// One case's result: the fastest run's stage times and the error.
#[derive(Debug, Clone)]
pub struct CaseResult {
    /// Stage times of the fastest run, ms, ending with "total".
    pub stages: Vec<(&'static str, f64)>,
    /// Whether a container was found.
    pub found: bool,
    /// Translation and orientation error against the truth, metres and radians.
    pub error: Option<(f64, f64)>,
}

/// Localizes in `case` once untimed and `repeat` times timed, in the
/// current pool, with `locator`'s buffers (as a robot's stream of clouds is).
pub fn run_case(case: &Case, repeat: usize, locator: &mut Locator) -> CaseResult {
    let cfg = LocateConfig::default();
    let mut best: Option<(f64, kitpick_perception::Localization)> = None;
    for k in 0..=repeat.max(1) {
        let t = Instant::now();
        let r = locator.locate(&case.cloud, case.up, &cfg);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        // Bad input is reported as no container (the CLI's locate names the reason).
        let Ok(loc) = r else {
            return CaseResult {
                stages: vec![("total", ms)],
                found: false,
                error: None,
            };
        };
        if k > 0 && best.as_ref().is_none_or(|b| ms < b.0) {
            best = Some((ms, loc.clone()));
        }
    }
    let (_, loc) = best.expect("at least one timed run");
    let error = match (&loc.container, &case.truth) {
        (Some(c), Some(t)) => Some((
            translation_error(t, &c.t_camera_grasp),
            orientation_error(t, &c.t_camera_grasp),
        )),
        _ => None,
    };
    CaseResult {
        stages: loc.timing_ms,
        found: loc.container.is_some(),
        error,
    }
}

/// A group's figures at one thread count.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GroupReport {
    /// The group.
    pub group: String,
    /// Rayon threads.
    pub threads: usize,
    /// Clouds in it.
    pub clouds: usize,
    /// Median points per cloud (stored, finite or not).
    pub points: usize,
    /// Total time over the clouds (each its fastest run).
    pub total: Spread,
    /// Median over the clouds of each stage's time, ms, in pipeline order.
    pub stages: Vec<(String, f64)>,
    /// Clouds in which a container was found.
    pub found: usize,
    /// Clouds with a known truth.
    pub with_truth: usize,
    /// Median translation error, mm (clouds with truth and a container).
    pub median_error_mm: Option<f64>,
    /// Largest translation error, mm.
    pub max_error_mm: Option<f64>,
    /// Median orientation error, degrees.
    pub median_error_deg: Option<f64>,
}

/// Benchmarks every group of `cases` at each thread count.
pub fn run(cases: &[Case], timing: &Timing) -> Result<Vec<GroupReport>, BenchError> {
    let groups = crate::groups_of(cases.iter().map(|c| c.group.as_str()));
    let results = in_pool(timing.threads, || {
        let mut locator = Locator::new();
        if let Some(c) = cases.first() {
            let cfg = LocateConfig::default();
            crate::warm_up(timing.warmup, || {
                let _ = locator.locate(&c.cloud, c.up, &cfg);
            });
        }
        cases
            .iter()
            .map(|c| run_case(c, timing.repeat, &mut locator))
            .collect::<Vec<_>>()
    })?;
    Ok(groups
        .into_iter()
        .map(|g| {
            let (cs, rs): (Vec<&Case>, Vec<&CaseResult>) = cases
                .iter()
                .zip(&results)
                .filter(|(c, _)| c.group == g)
                .unzip();
            summarize(g, timing.threads, &cs, &rs)
        })
        .collect())
}

fn summarize(group: &str, threads: usize, cs: &[&Case], rs: &[&CaseResult]) -> GroupReport {
    let totals: Vec<f64> = rs
        .iter()
        .filter_map(|r| r.stages.last().map(|s| s.1))
        .collect();
    // Stage names in pipeline order as the first full run gave them.
    let names: Vec<&'static str> = rs
        .iter()
        .max_by_key(|r| r.stages.len())
        .map(|r| r.stages.iter().map(|s| s.0).collect())
        .unwrap_or_default();
    let stages = names
        .iter()
        .map(|&n| {
            let v: Vec<f64> = rs
                .iter()
                .map(|r| r.stages.iter().find(|s| s.0 == n).map_or(0.0, |s| s.1))
                .collect();
            (n.to_string(), median(&v))
        })
        .collect();
    let errs: Vec<(f64, f64)> = rs.iter().filter_map(|r| r.error).collect();
    let mm: Vec<f64> = errs.iter().map(|e| e.0 * 1e3).collect();
    let deg: Vec<f64> = errs.iter().map(|e| e.1.to_degrees()).collect();
    let points: Vec<f64> = cs.iter().map(|c| c.cloud.len() as f64).collect();
    GroupReport {
        group: group.to_string(),
        threads,
        clouds: cs.len(),
        points: median(&points) as usize,
        total: Spread::of(&totals).unwrap_or(Spread {
            median_ms: f64::NAN,
            fastest_ms: f64::NAN,
            slowest_ms: f64::NAN,
        }),
        stages,
        found: rs.iter().filter(|r| r.found).count(),
        with_truth: cs.iter().filter(|c| c.truth.is_some()).count(),
        median_error_mm: (!mm.is_empty()).then(|| median(&mm)),
        max_error_mm: mm.iter().copied().reduce(f64::max),
        median_error_deg: (!deg.is_empty()).then(|| median(&deg)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unorganized_keeps_every_finite_point_once() {
        let pts: Vec<[f32; 3]> = (0..60)
            .map(|i| {
                if i % 7 == 0 {
                    [f32::NAN; 3]
                } else {
                    [i as f32, 0.0, 1.0]
                }
            })
            .collect();
        let c = PointCloud::organized(pts, 10, 6).unwrap();
        let u = unorganize(&c);
        assert!(!u.is_organized());
        let mut xs: Vec<i32> = u.points.iter().map(|p| p[0] as i32).collect();
        assert_ne!(
            xs.windows(2).filter(|w| w[1] == w[0] + 1).count(),
            xs.len() - 1
        );
        xs.sort();
        let want: Vec<i32> = (0..60).filter(|i| i % 7 != 0).collect();
        assert_eq!(xs, want);
    }

    #[test]
    fn truth_sidecars_are_read_and_checked() {
        let dir = std::env::temp_dir().join(format!("kitpick-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cloud = dir.join("a.pcd");
        assert!(truth_of(&cloud).unwrap().is_none());
        std::fs::write(
            dir.join("a.truth.json"),
            r#"{"up": [0, -1, 0], "grasp_position": [0.1, 0.2, 0.5],
                "grasp_x": [1, 0, 0], "grasp_z": [0, 0, 1]}"#,
        )
        .unwrap();
        let (up, t) = truth_of(&cloud).unwrap().unwrap();
        assert_eq!(up, Vec3::new(0.0, -1.0, 0.0));
        assert!((t.translation.vector - Vec3::new(0.1, 0.2, 0.5)).norm() < 1e-12);
        // y = z × x points down, as in the camera frame.
        assert!((t.rotation * Vec3::y() - Vec3::y()).norm() < 1e-12);
        std::fs::write(dir.join("a.truth.json"), r#"{"up": [0, 1]}"#).unwrap();
        let e = truth_of(&cloud).unwrap_err().to_string();
        assert!(e.contains("\"up\" must be 3 numbers"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn sim_groups_report_accuracy() {
        let cases = cases(&Source::Sim, 1).unwrap();
        assert_eq!(cases.len(), 3);
        let rep = run(
            &cases,
            &Timing {
                repeat: 1,
                threads: 1,
                warmup: std::time::Duration::ZERO,
            },
        )
        .unwrap();
        assert_eq!(rep.len(), 3);
        for g in &rep {
            assert_eq!(g.clouds, 1);
            assert_eq!(g.stages.last().unwrap().0, "total");
            assert!(g.total.median_ms > 0.0);
            assert_eq!(g.with_truth, 1);
        }
    }
}
