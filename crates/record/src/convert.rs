//! kitpick's types as Foxglove messages.

use crate::timestamp;
use foxglove::bytes::Bytes;
use foxglove::messages::{
    packed_element_field::NumericType, CameraCalibration, Color, FrameTransform,
    PackedElementField, PointCloud, Pose as PoseMsg, Quaternion, RawImage, Vector3,
};
use kitpick_geometry::{PinholeIntrinsics, Pose};

/// A pose as Foxglove's `Pose`.
pub fn pose_msg(p: &Pose) -> PoseMsg {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    PoseMsg {
        position: Some(Vector3 {
            x: t.x,
            y: t.y,
            z: t.z,
        }),
        orientation: Some(Quaternion {
            x: q.x,
            y: q.y,
            z: q.z,
            w: q.w,
        }),
    }
}

/// `t_parent_child` as a transform from `parent` to `child`.
pub fn frame_transform(
    parent: &str,
    child: &str,
    t_parent_child: &Pose,
    stamp: f64,
) -> FrameTransform {
    let PoseMsg {
        position,
        orientation,
    } = pose_msg(t_parent_child);
    FrameTransform {
        timestamp: Some(timestamp(stamp)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: position,
        rotation: orientation,
    }
}

/// Pinhole intrinsics (distortion removed) as a calibration.
pub fn calibration(k: &PinholeIntrinsics, frame_id: &str, stamp: f64) -> CameraCalibration {
    CameraCalibration {
        timestamp: Some(timestamp(stamp)),
        frame_id: frame_id.into(),
        width: k.width,
        height: k.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

/// A greyscale image as `mono8`.
pub fn mono8(img: &image::GrayImage, frame_id: &str, stamp: f64) -> RawImage {
    RawImage {
        timestamp: Some(timestamp(stamp)),
        frame_id: frame_id.into(),
        width: img.width(),
        height: img.height(),
        encoding: "mono8".into(),
        step: img.width(),
        data: Bytes::copy_from_slice(img.as_raw()),
    }
}

/// An organized cloud's depth (z, millimetres, 0 = none) as a `16UC1` image.
pub fn depth_mm(cloud: &kitpick_cloud::PointCloud, frame_id: &str, stamp: f64) -> RawImage {
    let mut data = Vec::with_capacity(cloud.points.len() * 2);
    for p in &cloud.points {
        let mm = if p[2].is_finite() && p[2] > 0.0 {
            (p[2] * 1000.0).round().min(65535.0) as u16
        } else {
            0
        };
        data.extend_from_slice(&mm.to_le_bytes());
    }
    RawImage {
        timestamp: Some(timestamp(stamp)),
        frame_id: frame_id.into(),
        width: cloud.width as u32,
        height: cloud.height as u32,
        encoding: "16UC1".into(),
        step: cloud.width as u32 * 2,
        data: Bytes::from(data),
    }
}

/// Points (finite ones only) as a cloud of float32 x, y, z, with optional
/// per-point colours (float32 red, green, blue, alpha in 0..1).
pub fn point_cloud(
    points: impl Iterator<Item = ([f32; 3], Option<[f32; 4]>)>,
    coloured: bool,
    frame_id: &str,
    stamp: f64,
) -> PointCloud {
    let names: &[&str] = if coloured {
        &["x", "y", "z", "red", "green", "blue", "alpha"]
    } else {
        &["x", "y", "z"]
    };
    let fields = names
        .iter()
        .enumerate()
        .map(|(i, n)| PackedElementField {
            name: (*n).into(),
            offset: 4 * i as u32,
            r#type: NumericType::Float32 as i32,
        })
        .collect();
    let mut data = Vec::new();
    for (p, c) in points {
        if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
            continue;
        }
        for v in p {
            data.extend_from_slice(&v.to_le_bytes());
        }
        if coloured {
            for v in c.unwrap_or([1.0; 4]) {
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    PointCloud {
        timestamp: Some(timestamp(stamp)),
        frame_id: frame_id.into(),
        pose: Some(pose_msg(&Pose::identity())),
        point_stride: 4 * names.len() as u32,
        fields,
        data: Bytes::from(data),
    }
}

/// An RGBA colour.
pub fn colour(c: [f32; 4]) -> Color {
    Color {
        r: c[0] as f64,
        g: c[1] as f64,
        b: c[2] as f64,
        a: c[3] as f64,
    }
}
