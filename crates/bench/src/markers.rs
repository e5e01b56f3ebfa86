//! The `markers` benchmark: detection time on groups of images, and recall,
//! false positives and corner RMS against a reference where one exists (the
//! simulator's ground truth, or what OpenCV found in the shared photos).

use crate::{in_pool, median, shared_data_dir, BenchError, Source, Spread, Timing};
use image::GrayImage;
use kitpick_markers::{DetectorConfig, Dictionary, MarkerDetector};
use kitpick_sim::marker_images::{marker_image, MarkerImageConfig};
use std::time::Instant;

/// Dictionaries of the simulated images (the five).
pub const SIM_DICTIONARIES: [&str; 5] = [
    "aruco_4x4_50",
    "aruco_5x5_100",
    "aruco_6x6_250",
    "aruco_original",
    "apriltag_36h11",
];

/// Corners of a marker: printed TL, TR, BR, BL, pixels.
pub type Corners = [[f64; 2]; 4];

/// What an image is known to hold.
#[derive(Debug, Clone)]
pub struct Reference {
    /// Markers (id, corners).
    pub markers: Vec<(u32, Corners)>,
    /// A detection matches a reference marker of its id when every corner
    /// is within this distance, pixels.
    pub tolerance_px: f64,
}

/// One image to detect in.
#[derive(Debug, Clone)]
pub struct Case {
    /// Group it is reported in.
    pub group: String,
    /// Its name.
    pub name: String,
    /// The image.
    pub image: GrayImage,
    /// The dictionary to look for.
    pub dictionary: Dictionary,
    /// What it holds, when known.
    pub reference: Option<Reference>,
}

/// The images of `source`: `count` simulated images per dictionary and size;
/// files are searched for `dictionary`.
pub fn cases(source: &Source, count: u64, dictionary: &str) -> Result<Vec<Case>, BenchError> {
    match source {
        Source::Sim => Ok(sim_cases(count)),
        Source::Shared => shared_cases(),
        Source::File(p) => {
            let dict = Dictionary::by_name(dictionary).ok_or_else(|| {
                BenchError::BadSetting(format!("unknown dictionary '{dictionary}'"))
            })?;
            let image = image::open(p)
                .map_err(|e| BenchError::file(p, format!("not a readable image: {e}")))?
                .to_luma8();
            Ok(vec![Case {
                group: p.display().to_string(),
                name: p.display().to_string(),
                image,
                dictionary: dict,
                reference: None,
            }])
        }
    }
}

fn sim_cases(count: u64) -> Vec<Case> {
    let mut out = Vec::new();
    for (w, h) in [(640, 480), (1280, 720)] {
        let cfg = MarkerImageConfig {
            width: w,
            height: h,
            ..MarkerImageConfig::default()
        };
        for (k, name) in SIM_DICTIONARIES.iter().enumerate() {
            let dict = Dictionary::by_name(name).expect("a predefined dictionary");
            for i in 0..count {
                let seed = 1000 * k as u64 + i + 1;
                let im = marker_image(seed, &dict, &cfg);
                out.push(Case {
                    group: format!("sim {w}x{h}"),
                    name: format!("{name} seed {seed}"),
                    image: im.image,
                    dictionary: dict,
                    reference: Some(Reference {
                        markers: im.markers.iter().map(|m| (m.id, m.corners)).collect(),
                        tolerance_px: 3.0,
                    }),
                });
            }
        }
    }
    out
}

/// OpenCV's dictionary name (`DICT_6X6_250`) as kitpick's (`aruco_6x6_250`).
pub fn from_opencv_name(cv: &str) -> Option<Dictionary> {
    let name = cv.strip_prefix("DICT_")?.to_ascii_lowercase();
    let name = if name.starts_with("apriltag") || name == "aruco_original" {
        name
    } else {
        format!("aruco_{name}")
    };
    Dictionary::by_name(&name)
}

fn shared_cases() -> Result<Vec<Case>, BenchError> {
    let dir = shared_data_dir().join("fiducials");
    let ref_path = dir.join("opencv_reference.json");
    let text =
        std::fs::read_to_string(&ref_path).map_err(|_| BenchError::NoSharedData(dir.clone()))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| BenchError::file(&ref_path, e))?;
    let bad = |m: &str| BenchError::file(&ref_path, m);
    let images = json["images"]
        .as_object()
        .ok_or_else(|| bad("no \"images\" object"))?;
    let mut out = Vec::new();
    for (rel, entry) in images {
        let path = dir.join(rel);
        let mut img = image::open(&path)
            .map_err(|e| BenchError::file(&path, e))?
            .to_luma8();
        // Photos cropped to the marker were padded with white for OpenCV too.
        if let Some(p) = entry["padded_white_border_px"].as_u64() {
            let p = p as u32;
            let mut padded = GrayImage::from_pixel(
                img.width() + 2 * p,
                img.height() + 2 * p,
                image::Luma([255]),
            );
            image::imageops::overlay(&mut padded, &img, p as i64, p as i64);
            img = padded;
        }
        for run in entry["runs"].as_array().into_iter().flatten() {
            // Runs with a custom dictionary (a YAML file) have no predefined counterpart.
            let Some(dict) = run["dictionary"].as_str().and_then(from_opencv_name) else {
                continue;
            };
            let sub = &run["subpix"];
            let ids = sub["ids"]
                .as_array()
                .ok_or_else(|| bad("a run without subpix ids"))?;
            let corners = sub["corners"]
                .as_array()
                .ok_or_else(|| bad("a run without subpix corners"))?;
            let markers = ids
                .iter()
                .zip(corners)
                .map(|(id, c)| Some((id.as_u64()? as u32, corners_of(c)?)))
                .collect::<Option<Vec<_>>>()
                .ok_or_else(|| bad("a marker's id or corners are not numbers"))?;
            out.push(Case {
                group: "shared photos (vs OpenCV)".into(),
                name: format!("{rel} {}", dict.name),
                image: img.clone(),
                dictionary: dict,
                reference: Some(Reference {
                    markers,
                    // OpenCV's corners are not the truth either: match loosely.
                    tolerance_px: 5.0,
                }),
            });
        }
    }
    Ok(out)
}

fn corners_of(v: &serde_json::Value) -> Option<Corners> {
    let a = v.as_array()?;
    if a.len() != 4 {
        return None;
    }
    let mut out = [[0.0; 2]; 4];
    for (o, p) in out.iter_mut().zip(a) {
        *o = [p[0].as_f64()?, p[1].as_f64()?];
    }
    Some(out)
}

/// Score of a set of detections against a reference.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Score {
    /// Reference markers.
    pub total: usize,
    /// Reference markers detected.
    pub found: usize,
    /// Detections matching no reference marker.
    pub false_positives: usize,
    /// Sum of squared corner distances of the matched markers, px².
    pub sq_sum: f64,
    /// Corners in `sq_sum`.
    pub corners: usize,
}

/// Scores `detected` (id, corners) against `reference`, each detection used once.
pub fn score(detected: &[(u32, Corners)], reference: &Reference) -> Score {
    let mut used = vec![false; detected.len()];
    let mut s = Score {
        total: reference.markers.len(),
        ..Score::default()
    };
    for (id, truth) in &reference.markers {
        let hit = detected.iter().enumerate().find(|(i, (did, c))| {
            !used[*i]
                && did == id
                && c.iter().zip(truth).all(|(a, b)| {
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt() < reference.tolerance_px
                })
        });
        if let Some((i, (_, c))) = hit {
            used[i] = true;
            s.found += 1;
            for (a, b) in c.iter().zip(truth) {
                s.sq_sum += (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
                s.corners += 1;
            }
        }
    }
    s.false_positives = used.iter().filter(|u| !**u).count();
    s
}

/// A group's figures at one thread count.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GroupReport {
    /// The group.
    pub group: String,
    /// Rayon threads.
    pub threads: usize,
    /// Images (image × dictionary runs) in it.
    pub images: usize,
    /// Detection time over the images (each its fastest run).
    pub detect: Spread,
    /// Markers detected in all.
    pub detected: usize,
    /// Reference markers (images with a reference).
    pub reference_markers: usize,
    /// Fraction of the reference markers detected.
    pub recall: Option<f64>,
    /// Detections matching no reference marker.
    pub false_positives: Option<usize>,
    /// RMS corner distance to the reference of the matched markers, px.
    pub corner_rms_px: Option<f64>,
}

/// Benchmarks every group of `cases` at `timing.threads` threads.
pub fn run(cases: &[Case], timing: &Timing) -> Result<Vec<GroupReport>, BenchError> {
    let groups = crate::groups_of(cases.iter().map(|c| c.group.as_str()));
    let cfg = DetectorConfig::default();
    let results: Vec<(f64, Vec<(u32, Corners)>)> = in_pool(timing.threads, || {
        // One detector for all, as a camera stream would use it (warm buffers).
        let mut det = MarkerDetector::default();
        if let Some(c) = cases.first() {
            crate::warm_up(timing.warmup, || {
                det.detect(&c.image, &c.dictionary, &cfg);
            });
        }
        cases
            .iter()
            .map(|c| {
                let mut found = det.detect(&c.image, &c.dictionary, &cfg);
                let mut best = f64::MAX;
                for _ in 0..timing.repeat.max(1) {
                    let t = Instant::now();
                    found = det.detect(&c.image, &c.dictionary, &cfg);
                    best = best.min(t.elapsed().as_secs_f64() * 1e3);
                }
                (best, found.into_iter().map(|m| (m.id, m.corners)).collect())
            })
            .collect()
    })?;
    Ok(groups
        .into_iter()
        .map(|g| {
            let mut times = Vec::new();
            let (mut detected, mut scored, mut any_ref) = (0, Score::default(), false);
            for (c, (ms, found)) in cases.iter().zip(&results).filter(|(c, _)| c.group == g) {
                times.push(*ms);
                detected += found.len();
                if let Some(r) = &c.reference {
                    any_ref = true;
                    let s = score(found, r);
                    scored.total += s.total;
                    scored.found += s.found;
                    scored.false_positives += s.false_positives;
                    scored.sq_sum += s.sq_sum;
                    scored.corners += s.corners;
                }
            }
            GroupReport {
                group: g.to_string(),
                threads: timing.threads,
                images: times.len(),
                detect: Spread::of(&times).expect("a group has an image"),
                detected,
                reference_markers: scored.total,
                recall: (any_ref && scored.total > 0)
                    .then(|| scored.found as f64 / scored.total as f64),
                false_positives: any_ref.then_some(scored.false_positives),
                corner_rms_px: (scored.corners > 0)
                    .then(|| (scored.sq_sum / scored.corners as f64).sqrt()),
            }
        })
        .collect())
}

/// Median of the medians of `reports` (for a one-line summary).
pub fn median_detect_ms(reports: &[GroupReport]) -> f64 {
    median(
        &reports
            .iter()
            .map(|r| r.detect.median_ms)
            .collect::<Vec<_>>(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn score_counts_hits_misses_and_false_positives() {
        let sq = |x: f64| [[x, 0.0], [x + 10.0, 0.0], [x + 10.0, 10.0], [x, 10.0]];
        let r = Reference {
            markers: vec![(1, sq(0.0)), (2, sq(50.0))],
            tolerance_px: 3.0,
        };
        let mut off = sq(0.0);
        off[0][0] += 1.0;
        let s = score(&[(1, off), (2, sq(90.0)), (7, sq(0.0))], &r);
        assert_eq!(
            (s.total, s.found, s.false_positives, s.corners),
            (2, 1, 2, 4)
        );
        assert!((s.sq_sum - 1.0).abs() < 1e-12);
    }

    #[test]
    fn opencv_names_map_to_ours() {
        assert_eq!(
            from_opencv_name("DICT_6X6_250").unwrap().name,
            "aruco_6x6_250"
        );
        assert_eq!(
            from_opencv_name("DICT_APRILTAG_36h11").unwrap().name,
            "apriltag_36h11"
        );
        assert_eq!(
            from_opencv_name("DICT_ARUCO_ORIGINAL").unwrap().name,
            "aruco_original"
        );
        assert!(from_opencv_name("tutorial_dict.yml").is_none());
    }

    #[test]
    fn sim_images_are_scored_against_their_truth() {
        let cases = cases(&Source::Sim, 1, "aruco_6x6_250").unwrap();
        assert_eq!(cases.len(), 10);
        let rep = run(
            &cases,
            &Timing {
                repeat: 1,
                threads: 1,
                warmup: std::time::Duration::ZERO,
            },
        )
        .unwrap();
        assert_eq!(rep.len(), 2);
        for g in &rep {
            assert_eq!(g.images, 5);
            assert!(g.recall.unwrap() > 0.5, "{g:?}");
            assert!(g.detect.median_ms > 0.0);
        }
    }
}
