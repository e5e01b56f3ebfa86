//! The ONNX person detector with a tiny YOLO-layout model made by
//! `tools/make_tiny_yolo.py` (committed as tests/data/tiny_yolo.onnx): a dark
//! block in the image is found, its box lands on the right place of the depth
//! image, and the safety distance is measured from depth inside it.
#![cfg(feature = "onnx")]

use kitpick_geometry::{PinholeIntrinsics, Pose};
use kitpick_robot::{DepthFrame, GreyFrame};
use kitpick_safety::onnx::{OnnxConfig, OnnxPersonDetector};
use kitpick_safety::{distance_in_box, PersonDetector, SceneContext};

fn model() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tiny_yolo.onnx")
}

#[test]
fn a_dark_block_is_a_person_at_the_depth_inside_its_box() {
    let mut det = OnnxPersonDetector::load(
        &model(),
        OnnxConfig {
            input: (64, 64),
            score_threshold: 0.5,
            ..OnnxConfig::default()
        },
    )
    .unwrap();
    // A light 640 × 480 image with a dark block on the model's cell (row 1, column 2).
    let mut img = image::GrayImage::from_pixel(640, 480, image::Luma([220]));
    for y in 130..230 {
        for x in 330..470 {
            img.put_pixel(x, y, image::Luma([15]));
        }
    }
    // Camera looking along base x at 0.5 m height (optical z = base x).
    let t_base_camera = kitpick_geometry::pose_from_axes(
        -nalgebra::Vector3::y(),
        -nalgebra::Vector3::z(),
        nalgebra::Vector3::x(),
        nalgebra::Vector3::new(0.0, 0.0, 0.5),
    );
    let grey = GreyFrame {
        image: img,
        intrinsics: PinholeIntrinsics::from_fov(640, 480, 1.2, 0.95),
        t_base_camera,
        stamp: 0.0,
    };
    let found = det.detect_grey(&grey).unwrap();
    assert_eq!(found.len(), 1, "{found:?}");
    let b = found[0].bbox;
    assert!(
        (b[0] - 320.0).abs() < 1.0
            && (b[2] - 480.0).abs() < 1.0
            && (b[1] - 120.0).abs() < 1.0
            && (b[3] - 240.0).abs() < 1.0,
        "{b:?}"
    );
    // A depth frame of the same camera: everything 1.5 m away.
    let k = PinholeIntrinsics::from_fov(160, 120, 1.2, 0.95);
    let points = (0..120)
        .flat_map(|v| (0..160).map(move |u| (u, v)))
        .map(|(u, v)| {
            let r = k.ray(u as f64, v as f64) * 1.5;
            [r.x as f32, r.y as f32, r.z as f32]
        });
    let depth = DepthFrame {
        cloud: kitpick_cloud::PointCloud {
            points: points.collect(),
            width: 160,
            height: 120,
        },
        intrinsics: k,
        t_base_camera,
        stamp: 0.0,
    };
    let dets = det.detect(Some(&grey), &depth, &SceneContext::default());
    assert_eq!(dets.len(), 1);
    let d = distance_in_box(&depth, &dets[0].bbox).unwrap();
    assert!((1.5..1.6).contains(&d), "distance {d}");
    // A uniform image holds nobody.
    let empty = GreyFrame {
        image: image::GrayImage::from_pixel(640, 480, image::Luma([220])),
        ..grey
    };
    assert!(det.detect_grey(&empty).unwrap().is_empty());
    let _ = Pose::identity();
}

#[test]
fn a_missing_or_broken_model_is_a_clear_error() {
    let e = OnnxPersonDetector::load(
        std::path::Path::new("/no/such/model.onnx"),
        OnnxConfig::default(),
    )
    .err()
    .unwrap();
    assert!(e.contains("/no/such/model.onnx"), "{e}");
    let p = std::env::temp_dir().join(format!("kitpick-bad-{}.onnx", std::process::id()));
    std::fs::write(&p, b"not a model").unwrap();
    let broken = OnnxPersonDetector::load(&p, OnnxConfig::default());
    let _ = std::fs::remove_file(&p);
    assert!(broken.is_err());
}
