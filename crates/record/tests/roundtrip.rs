//! A recorder's file read back with the `mcap` crate: the topics and schemas
//! documented, messages that decode to what was observed, log times that
//! never run backwards even when a frame is older than the last tick.

use foxglove::messages::{FrameTransforms, RawImage};
use foxglove::Decode;
use kitpick_geometry::{PinholeIntrinsics, Pose};
use kitpick_mission::Observer;
use kitpick_record::{MissionRecorder, Sinks};
use kitpick_robot::{CameraId, GreyFrame};
use std::collections::BTreeMap;

fn grey(stamp: f64) -> GreyFrame {
    let (w, h) = (32u32, 24u32);
    GreyFrame {
        image: image::GrayImage::from_fn(w, h, |x, y| image::Luma([(x + y) as u8])),
        intrinsics: PinholeIntrinsics {
            fx: 30.0,
            fy: 31.0,
            cx: 16.0,
            cy: 12.0,
            width: w,
            height: h,
        },
        t_base_camera: Pose::translation(0.3, 0.0, 0.5),
        stamp,
    }
}

#[test]
fn what_the_mission_shows_is_in_the_file_on_its_topics() {
    let dir = tempfile::Builder::new()
        .prefix("kitpick-record-")
        .tempdir()
        .unwrap();
    let path = dir.path().join("t.mcap");
    let mut rec = MissionRecorder::new(Sinks::open(Some(&path), None).unwrap());
    let hand = Pose::translation(0.5, 0.1, 0.6);
    rec.robot_state(10.0, &Pose::translation(1.0, 2.0, 0.0), &hand);
    rec.grey(CameraId::Hand, &grey(10.0));
    // A frame stamped before the last tick (a real robot's latency): its
    // log time is held at the latest given, so no topic runs backwards.
    rec.robot_state(10.5, &Pose::translation(1.1, 2.0, 0.0), &hand);
    rec.grey(CameraId::FrontLeft, &grey(10.2));
    rec.plan(10.6, &[[1.1, 2.0], [3.0, 4.0]]);
    rec.close().unwrap();

    let bytes = std::fs::read(&path).unwrap();
    let mut by_topic: BTreeMap<String, Vec<(u64, Vec<u8>, String)>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        by_topic.entry(m.channel.topic.clone()).or_default().push((
            m.log_time,
            m.data.into_owned(),
            schema,
        ));
    }
    for (topic, schema) in [
        ("/tf", "foxglove.FrameTransforms"),
        ("/camera/hand/image", "foxglove.RawImage"),
        ("/camera/hand/calibration", "foxglove.CameraCalibration"),
        ("/camera/front_left/image", "foxglove.RawImage"),
        ("/base/plan", "foxglove.PosesInFrame"),
        ("/base/path", "foxglove.PosesInFrame"),
    ] {
        let msgs = by_topic
            .get(topic)
            .unwrap_or_else(|| panic!("{topic} missing: {:?}", by_topic.keys()));
        assert!(msgs.iter().all(|m| m.2 == schema), "{topic}");
        assert!(
            msgs.windows(2).all(|w| w[0].0 <= w[1].0),
            "{topic} runs backwards"
        );
    }
    let img = RawImage::decode(&by_topic["/camera/hand/image"][0].1[..]).unwrap();
    assert_eq!(
        (img.width, img.height, img.encoding.as_str()),
        (32, 24, "mono8")
    );
    assert_eq!(img.data[24 * 32 - 1], (31 + 23) as u8);
    assert_eq!(img.frame_id, "hand_camera");
    // The front-left image (stamped 10.2 s) is logged at 10.5 s, after the tick.
    assert_eq!(by_topic["/camera/front_left/image"][0].0, 10_500_000_000);
    // The hand camera hangs on the hand: hand → hand_camera = hand⁻¹ · base → camera.
    let tf: Vec<_> = by_topic["/tf"]
        .iter()
        .flat_map(|m| FrameTransforms::decode(&m.1[..]).unwrap().transforms)
        .collect();
    let cam = tf
        .iter()
        .find(|t| t.child_frame_id == "hand_camera")
        .unwrap();
    assert_eq!(cam.parent_frame_id, "hand");
    let v = cam.translation.unwrap();
    assert!((v.x + 0.2).abs() < 1e-12 && (v.y + 0.1).abs() < 1e-12 && (v.z + 0.1).abs() < 1e-12);
}
