//! The Spot driver against the served simulator over TLS on loopback: every
//! robot-interface call checked against the simulator's ground truth, and
//! the faults a real link has (a refused login, a lease taken away, the
//! server gone) reported as they should be.

use std::time::{Duration, Instant};

use kitpick_geometry::Pose;
use kitpick_robot::{CameraId, Capture, Frame, Robot, RobotError};
use kitpick_spot::{EstopMode, SpotConfig, SpotRobot, Step};

const SKEW: f64 = 3.7;

/// The simulator served as a Spot, with its TLS folder (removed when the
/// caller drops it).
fn serve(
    rt: &tokio::runtime::Runtime,
    name: &str,
    scale: f64,
) -> (kitpick_spot_sim::Running, tempfile::TempDir) {
    let dir = tempfile::Builder::new()
        .prefix(&format!("kitpick-spot-driver-{name}-"))
        .tempdir()
        .unwrap();
    let running = rt
        .block_on(kitpick_spot_sim::start(kitpick_spot_sim::ServeConfig {
            addr: "127.0.0.1:0".parse().unwrap(),
            scenario: kitpick_sim::Scenario::default_scenario(),
            seed: 5,
            time_scale: scale,
            clock_skew: SKEW,
            credentials: kitpick_spot_sim::Credentials {
                user: "user".into(),
                password: "pw".into(),
                token_lifetime: Duration::from_secs(3600),
            },
            tls_dir: dir.path().to_path_buf(),
            lease_stale_after: Duration::from_secs(5),
            truth_log: None,
        }))
        .unwrap();
    (running, dir)
}

fn config(s: &kitpick_spot_sim::Running, password: &str) -> SpotConfig {
    SpotConfig {
        url: format!("spot://{}", s.addr).parse().unwrap(),
        ca_pem: s.ca_pem.clone(),
        user: "user".into(),
        password: password.into(),
        client_name: "kitpick-test".into(),
        take_lease: false,
        estop: EstopMode::SelfManaged { timeout: 3.0 },
    }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn driver_calls_match_the_simulators_ground_truth() {
    let rt = runtime();
    let (served, _tls) = serve(&rt, "calls", 4.0);
    let e = SpotRobot::connect(&config(&served, "wrong")).err().unwrap();
    assert_eq!(e.step, Step::Authenticate, "{e}");

    let mut robot = SpotRobot::connect(&config(&served, "pw")).unwrap();
    assert_eq!(robot.id(), "spot-01");
    assert!(
        (robot.clock_skew()
            - (served.shared.clock.robot_now() - kitpick_spot_api::client::unix_now()))
        .abs()
            < 0.05
    );
    assert!(robot.now() >= 0.0 && robot.now() < 1.0, "{}", robot.now());

    // Base: 0.3 m/s re-commanded every 0.1 s for 2 s of robot time.
    let truth0 = served.shared.model().driver.robot.t_world_base;
    let odom0 = robot.odometry();
    let t0 = robot.now();
    while robot.now() - t0 < 2.0 {
        robot.command_base_velocity(0.3, 0.0, 0.0);
        robot.wait(0.1);
    }
    let odom1 = robot.odometry();
    let moved_odom = ((odom1[0] - odom0[0]).powi(2) + (odom1[1] - odom0[1]).powi(2)).sqrt();
    let truth1 = served.shared.model().driver.robot.t_world_base;
    let moved = (truth1.translation.vector - truth0.translation.vector).norm();
    assert!((moved - 0.55).abs() < 0.1, "moved {moved} m");
    assert!(
        (moved_odom - moved).abs() < 0.02,
        "odometry {moved_odom} m, truth {moved} m"
    );
    // Nobody re-commands: the base stops by itself within the velocity hold (0.6 s) and its ramp.
    robot.wait(1.2);
    let a = robot.odometry();
    robot.wait(0.5);
    let b = robot.odometry();
    assert!(
        ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt() < 1e-4,
        "still moving"
    );
    assert!(robot.state().velocity[0].abs() < 1e-6);

    // Hand: a base-frame target reached, in the driver's and the simulator's eyes.
    let target = Pose::translation(0.8, 0.1, 0.6);
    robot.command_hand(target, 0.02).unwrap();
    let t0 = Instant::now();
    while robot.arm_moving() {
        robot.wait(0.05);
        assert!(t0.elapsed() < Duration::from_secs(10));
    }
    let seen = robot.hand_pose();
    assert!((seen.translation.vector - target.translation.vector).norm() < 1e-6);
    let truth = served.shared.model().driver.robot.t_base_hand;
    assert!((truth.translation.vector - target.translation.vector).norm() < 1e-6);
    match robot.command_hand(Pose::translation(3.0, 0.0, 0.5), 0.02) {
        Err(RobotError::OutOfReach(_)) => {}
        other => panic!("expected out of reach, got {other:?}"),
    }

    // Cameras: intrinsics and pose as the simulator's own capture.
    let Frame::Depth(d) = robot.capture(CameraId::Hand, Capture::Depth).unwrap() else {
        panic!()
    };
    let Ok(Frame::Depth(truth)) = served
        .shared
        .model()
        .driver
        .capture(CameraId::Hand, Capture::Depth)
    else {
        panic!()
    };
    assert_eq!((d.cloud.width, d.cloud.height), (224, 171));
    assert!((d.intrinsics.fx - truth.intrinsics.fx).abs() < 1e-9);
    assert!(
        (d.t_base_camera.translation.vector - truth.t_base_camera.translation.vector).norm() < 1e-6
    );
    assert!(
        d.t_base_camera
            .rotation
            .angle_to(&truth.t_base_camera.rotation)
            < 1e-9
    );
    let Frame::Depth(small) = robot
        .capture(CameraId::FrontLeft, Capture::DepthDecimated(4))
        .unwrap()
    else {
        panic!()
    };
    assert_eq!((small.cloud.width, small.cloud.height), (106, 60));
    let Frame::Grey(g) = robot.capture(CameraId::FrontLeft, Capture::Grey).unwrap() else {
        panic!()
    };
    assert_eq!(g.image.dimensions(), (640, 480));
    assert!(g.stamp <= robot.now() && g.stamp > robot.now() - 1.0);

    // Gripper.
    let closed = robot.close_gripper(40.0);
    assert!(!closed.holding && closed.opening < 1e-3, "{closed:?}");
    robot.open_gripper();
    assert!((robot.gripper().opening - 0.09).abs() < 1e-6);
    assert!(robot.state().fault.is_none(), "{:?}", robot.state().fault);
    assert!(robot.health().is_ok());

    // Someone else takes the lease: refused without --take-lease, then taken; we see it within 1.5 s.
    let e = SpotRobot::connect(&SpotConfig {
        estop: EstopMode::External,
        ..config(&served, "pw")
    })
    .err()
    .unwrap();
    assert_eq!(e.step, Step::Lease, "{e}");
    assert!(e.message.contains("--take-lease"), "{e}");
    let mut other = SpotRobot::connect(&SpotConfig {
        estop: EstopMode::External,
        take_lease: true,
        ..config(&served, "pw")
    })
    .unwrap();
    let t0 = Instant::now();
    while robot.health().is_ok() {
        assert!(
            t0.elapsed() < Duration::from_millis(1500),
            "no fault after the lease was taken"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let fault = robot.health().unwrap_err().to_string();
    assert!(fault.contains("lease"), "{fault}");
    other.close(false).unwrap();
    drop(robot);
    rt.block_on(served.shutdown()).unwrap();
}

#[test]
fn a_lost_server_becomes_a_fault_within_a_second() {
    let rt = runtime();
    let (served, _tls) = serve(&rt, "lost", 1.0);
    let mut robot = SpotRobot::connect(&config(&served, "pw")).unwrap();
    robot.command_base_velocity(0.2, 0.0, 0.0);
    rt.block_on(served.shutdown()).unwrap();
    let t0 = Instant::now();
    let fault = loop {
        if let Err(f) = robot.health() {
            break f.to_string();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(1),
            "no fault 1 s after the server went away"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(!fault.is_empty());
    assert!(robot.capture(CameraId::Hand, Capture::Depth).is_err());
}

#[test]
fn a_missed_estop_release_refuses_power() {
    let rt = runtime();
    let (served, _tls) = serve(&rt, "estop", 1.0);
    // External E-Stop that nobody runs: the robot is E-Stopped.
    let e = SpotRobot::connect(&SpotConfig {
        estop: EstopMode::External,
        ..config(&served, "pw")
    })
    .err()
    .unwrap();
    assert_eq!(e.step, Step::Estop, "{e}");
    rt.block_on(served.shutdown()).unwrap();
}
