//! The served Spot through kitpick's generated client, over TLS on
//! loopback: the kitting client's sequence with its figures, checked against
//! the simulator's ground truth, and bad requests answered without harm.

use std::time::Duration;

use kitpick_geometry::Pose;
use kitpick_robot::Robot;
use kitpick_spot_api::api;
use kitpick_spot_sim::convert;
use tonic::transport::Channel;

use kitpick_spot_api::client::{self, Authed, Bearer};

async fn channel(addr: std::net::SocketAddr, ca: &str, authority: &str) -> Channel {
    client::channel(&addr.to_string(), ca, authority)
        .await
        .unwrap()
}

fn bearer(token: &str) -> Bearer {
    Bearer::new(token)
}

fn header() -> Option<api::RequestHeader> {
    client::header("kitpick-test", now())
}

fn now() -> f64 {
    client::unix_now()
}

fn ok(h: &Option<api::ResponseHeader>) -> bool {
    h.as_ref()
        .and_then(|h| h.error.as_ref())
        .is_some_and(|e| e.code == api::common_error::Code::Ok as i32)
}

fn config(dir: &std::path::Path, skew: f64) -> kitpick_spot_sim::ServeConfig {
    kitpick_spot_sim::ServeConfig {
        addr: "127.0.0.1:0".parse().unwrap(),
        scenario: kitpick_sim::Scenario::default_scenario(),
        seed: 7,
        time_scale: 4.0,
        clock_skew: skew,
        credentials: kitpick_spot_sim::Credentials {
            user: "user".into(),
            password: "secret".into(),
            token_lifetime: Duration::from_secs(3600),
        },
        tls_dir: dir.to_path_buf(),
        lease_stale_after: Duration::from_secs(5),
        truth_log: None,
    }
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("kitpick-spot-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

struct Clients {
    state: api::robot_state_service_client::RobotStateServiceClient<Authed>,
    command: api::robot_command_service_client::RobotCommandServiceClient<Authed>,
    image: api::image_service_client::ImageServiceClient<Authed>,
    lease: api::lease_service_client::LeaseServiceClient<Authed>,
    power: api::power_service_client::PowerServiceClient<Authed>,
    estop: api::estop_service_client::EstopServiceClient<Authed>,
    time: api::time_sync_service_client::TimeSyncServiceClient<Authed>,
}

async fn login(addr: std::net::SocketAddr, ca: &str, password: &str) -> Result<String, i32> {
    let mut auth = api::auth_service_client::AuthServiceClient::new(
        channel(addr, ca, "auth.spot.robot").await,
    );
    let r = auth
        .get_auth_token(api::GetAuthTokenRequest {
            header: header(),
            username: "user".into(),
            password: password.into(),
            token: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    assert!(ok(&r.header));
    if r.status == api::get_auth_token_response::Status::Ok as i32 {
        Ok(r.token)
    } else {
        Err(r.status)
    }
}

async fn clients(addr: std::net::SocketAddr, ca: &str, token: &str) -> Clients {
    use api::estop_service_client::EstopServiceClient;
    use api::image_service_client::ImageServiceClient;
    use api::lease_service_client::LeaseServiceClient;
    use api::power_service_client::PowerServiceClient;
    use api::robot_command_service_client::RobotCommandServiceClient;
    use api::robot_state_service_client::RobotStateServiceClient;
    use api::time_sync_service_client::TimeSyncServiceClient;
    Clients {
        state: RobotStateServiceClient::with_interceptor(
            channel(addr, ca, "state.spot.robot").await,
            bearer(token),
        ),
        command: RobotCommandServiceClient::with_interceptor(
            channel(addr, ca, "command.spot.robot").await,
            bearer(token),
        ),
        image: ImageServiceClient::with_interceptor(
            channel(addr, ca, "api.spot.robot").await,
            bearer(token),
        ),
        lease: LeaseServiceClient::with_interceptor(
            channel(addr, ca, "api.spot.robot").await,
            bearer(token),
        ),
        power: PowerServiceClient::with_interceptor(
            channel(addr, ca, "power.spot.robot").await,
            bearer(token),
        ),
        estop: EstopServiceClient::with_interceptor(
            channel(addr, ca, "estop.spot.robot").await,
            bearer(token),
        ),
        time: TimeSyncServiceClient::with_interceptor(
            channel(addr, ca, "api.spot.robot").await,
            bearer(token),
        ),
    }
}

/// Sets up the E-Stop as `force_simple_setup` does, with an endpoint of
/// `timeout_s` seconds, and checks in once; returns the endpoint and the
/// challenge to answer next.
async fn estop_setup(c: &mut Clients, timeout_s: f64) -> (api::EstopEndpoint, u64) {
    let cfg = c
        .estop
        .get_estop_config(api::GetEstopConfigRequest {
            header: header(),
            target_config_id: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    let endpoint = api::EstopEndpoint {
        role: "PDB_rooted".into(),
        name: "test".into(),
        timeout: Some(convert::duration(timeout_s)),
        ..Default::default()
    };
    let set = c
        .estop
        .set_estop_config(api::SetEstopConfigRequest {
            header: header(),
            config: Some(api::EstopConfig {
                endpoints: vec![endpoint.clone()],
                unique_id: String::new(),
            }),
            target_config_id: cfg.active_config.unwrap().unique_id,
        })
        .await
        .unwrap()
        .into_inner();
    let active = set.active_config.unwrap();
    let reg = c
        .estop
        .register_estop_endpoint(api::RegisterEstopEndpointRequest {
            header: header(),
            target_endpoint: Some(api::EstopEndpoint {
                role: "PDB_rooted".into(),
                ..Default::default()
            }),
            target_config_id: active.unique_id.clone(),
            new_endpoint: Some(active.endpoints[0].clone()),
        })
        .await
        .unwrap()
        .into_inner();
    let ep = reg.new_endpoint.unwrap();
    let first = c
        .estop
        .estop_check_in(api::EstopCheckInRequest {
            header: header(),
            endpoint: Some(ep.clone()),
            challenge: 0,
            response: 0,
            stop_level: api::EstopStopLevel::EstopLevelCut as i32,
        })
        .await
        .unwrap()
        .into_inner();
    let second = c
        .estop
        .estop_check_in(api::EstopCheckInRequest {
            header: header(),
            endpoint: Some(ep.clone()),
            challenge: first.challenge,
            response: !first.challenge,
            stop_level: api::EstopStopLevel::EstopLevelNone as i32,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        second.status,
        api::estop_check_in_response::Status::Ok as i32
    );
    (ep, second.challenge)
}

fn sub(lease: &api::Lease, n: u32) -> Option<api::Lease> {
    let mut l = lease.clone();
    l.sequence.push(n);
    l.client_names.push("kitpick-test".into());
    Some(l)
}

/// `AcquireLease` of the body.
async fn acquire_body(c: &mut Clients) -> api::AcquireLeaseResponse {
    c.lease
        .acquire_lease(api::AcquireLeaseRequest {
            header: header(),
            resource: "body".into(),
        })
        .await
        .unwrap()
        .into_inner()
}

/// Turns the motors on with `lease`; whether they came on within 4 s.
async fn power_on(c: &mut Clients, lease: Option<api::Lease>) -> bool {
    let p = c
        .power
        .power_command(api::PowerCommandRequest {
            header: header(),
            lease,
            request: kitpick_spot_sim::model::REQUEST_ON_MOTORS,
        })
        .await
        .unwrap()
        .into_inner();
    assert!(ok(&p.header));
    for _ in 0..200 {
        let f = c
            .power
            .power_command_feedback(api::PowerCommandFeedbackRequest {
                header: header(),
                power_command_id: p.power_command_id,
            })
            .await
            .unwrap()
            .into_inner();
        if f.status == api::PowerCommandStatus::StatusSuccess as i32 {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    false
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kitting_client_sequence_over_tls() {
    let dir = tmp("sequence");
    let skew = -2.5;
    let running = kitpick_spot_sim::start(config(&dir, skew)).await.unwrap();
    let addr = running.addr;
    let ca = std::fs::read_to_string(dir.join("ca.pem")).unwrap();

    assert_eq!(login(addr, &ca, "wrong").await, Err(2), "wrong password");
    let token = login(addr, &ca, "secret").await.unwrap();
    let mut c = clients(addr, &ca, &token).await;

    // A call without a token is refused as a real robot does.
    let mut anon = api::robot_state_service_client::RobotStateServiceClient::new(
        channel(addr, &ca, "state.spot.robot").await,
    );
    let e = anon
        .get_robot_state(api::RobotStateRequest { header: header() })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated);

    // Time sync: the skew is found within a few milliseconds.
    let ts = c
        .time
        .time_sync_update(api::TimeSyncUpdateRequest {
            header: header(),
            previous_round_trip: None,
            clock_identifier: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    let found = convert::duration_seconds(
        ts.state
            .as_ref()
            .unwrap()
            .best_estimate
            .as_ref()
            .unwrap()
            .clock_skew
            .as_ref()
            .unwrap(),
    )
    .unwrap();
    // The served clock runs 4x: its skew is what it is at this moment.
    let expected = running.shared.clock.robot_now() - now();
    assert!(
        (found - expected).abs() < 0.05,
        "skew {found}, expected {expected}"
    );
    let clock = ts.clock_identifier.clone();

    // Lease, E-Stop, power on.
    let lease = acquire_body(&mut c).await.lease.unwrap();
    let mut seq = 0;
    let mut next = || {
        seq += 1;
        sub(&lease, seq)
    };
    let (_endpoint, _challenge) = estop_setup(&mut c, 9.0).await;
    assert!(power_on(&mut c, next()).await, "motors on");

    // Stand, then a velocity command whose end time is on the robot clock.
    let command = |lease, cmd: api::robot_command::Command, clock: &str| api::RobotCommandRequest {
        header: header(),
        lease,
        command: Some(api::RobotCommand { command: Some(cmd) }),
        clock_identifier: clock.into(),
    };
    let mobility = |m: api::mobility_command::request::Command| {
        api::robot_command::Command::SynchronizedCommand(api::synchronized_command::Request {
            mobility_command: Some(api::mobility_command::Request {
                command: Some(m),
                params: None,
            }),
            ..Default::default()
        })
    };
    let stand = c
        .command
        .robot_command(command(
            next(),
            mobility(api::mobility_command::request::Command::StandRequest(
                Default::default(),
            )),
            &clock,
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        stand.status,
        api::robot_command_response::Status::Ok as i32,
        "{}",
        stand.message
    );
    tokio::time::sleep(Duration::from_millis(400)).await; // 1.6 simulated seconds
    let odom0 = running.shared.model().driver.odometry();
    let truth0 = running.shared.model().driver.robot.t_world_base;
    let robot_now = running.shared.clock.robot_now();
    let v = c
        .command
        .robot_command(command(
            next(),
            mobility(api::mobility_command::request::Command::Se2VelocityRequest(
                api::se2_velocity_command::Request {
                    // Robot clock = simulated time: 2 s (0.5 s of wall time at 4x).
                    end_time: Some(convert::timestamp(robot_now + 2.0)),
                    se2_frame_name: "body".into(),
                    velocity: Some(api::Se2Velocity {
                        linear: Some(api::Vec2 { x: 0.25, y: 0.0 }),
                        angular: 0.0,
                    }),
                    slew_rate_limit: None,
                },
            )),
            &clock,
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        v.status,
        api::robot_command_response::Status::Ok as i32,
        "{}",
        v.message
    );
    tokio::time::sleep(Duration::from_millis(900)).await;
    let st = c
        .state
        .get_robot_state(api::RobotStateRequest { header: header() })
        .await
        .unwrap()
        .into_inner()
        .robot_state
        .unwrap();
    let snap = st.kinematic_state.unwrap().transforms_snapshot.unwrap();
    let t_odom_body = convert::a_tform_b(&snap, "odom", "body").unwrap();
    let moved_odom = ((t_odom_body.translation.x - odom0[0]).powi(2)
        + (t_odom_body.translation.y - odom0[1]).powi(2))
    .sqrt();
    let truth1 = running.shared.model().driver.robot.t_world_base;
    let moved_truth = (truth1.translation.vector - truth0.translation.vector).norm();
    // 0.25 m/s for 2 s with 1 m/s² ramps: ~0.5 m in the world and in odometry.
    assert!((moved_truth - 0.5).abs() < 0.05, "moved {moved_truth} m");
    assert!(
        (moved_odom - moved_truth).abs() < 0.02,
        "odom {moved_odom} vs {moved_truth}"
    );
    assert!((t_odom_body.translation.z - kitpick_spot_sim::model::BODY_HEIGHT).abs() < 1e-9);

    // Hand depth: the decoded image is the simulator's depth in millimetres.
    let img = c
        .image
        .get_image(api::GetImageRequest {
            header: header(),
            image_requests: vec![api::ImageRequest {
                image_source_name: "hand_depth".into(),
                quality_percent: 75.0,
                ..Default::default()
            }],
        })
        .await
        .unwrap()
        .into_inner();
    let r = &img.image_responses[0];
    assert_eq!(r.status, api::image_response::Status::Ok as i32);
    let shot = r.shot.as_ref().unwrap();
    let image = shot.image.as_ref().unwrap();
    assert_eq!((image.cols, image.rows), (224, 171));
    assert_eq!(r.source.as_ref().unwrap().depth_scale, 1000.0);
    let depth: Vec<u16> = image
        .data
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    // The same camera through the simulator directly (its own noise draw).
    let frame = {
        let mut m = running.shared.model();
        m.driver
            .capture(kitpick_robot::CameraId::Hand, kitpick_robot::Capture::Depth)
            .unwrap()
    };
    let kitpick_robot::Frame::Depth(d) = frame else {
        panic!("depth")
    };
    let mut diffs: Vec<f64> = depth
        .iter()
        .zip(&d.cloud.points)
        .filter(|(v, p)| **v > 0 && p[2].is_finite())
        // In units of the ToF's noise (σ 2 mm at 0.4 m, growing with z²): two
        // independent draws of the same scene differ by ~1 σ√2 at the median.
        .map(|(v, p)| {
            let z = p[2] as f64;
            (*v as f64 / 1000.0 - z).abs() / f64::max(0.002 * (z / 0.4).powi(2), 0.001)
        })
        .collect();
    assert!(diffs.len() > 1000, "{} valid pixels", diffs.len());
    diffs.sort_by(f64::total_cmp);
    let median = diffs[diffs.len() / 2];
    assert!(median < 2.0, "median depth difference {median} σ");
    // The camera pose in the image's snapshot is the simulator's.
    let t_body_cam = convert::a_tform_b(
        shot.transforms_snapshot.as_ref().unwrap(),
        "body",
        "hand_depth_sensor",
    )
    .unwrap();
    let t_base_cam = Pose::translation(0.0, 0.0, kitpick_spot_sim::model::BODY_HEIGHT) * t_body_cam;
    assert!((t_base_cam.translation.vector - d.t_base_camera.translation.vector).norm() < 1e-6);

    // Arm Cartesian move in `body`: the hand gets there in the simulator.
    let target = Pose::translation(0.7, -0.1, 0.2);
    let arm = c
        .command
        .robot_command(command(
            next(),
            api::robot_command::Command::SynchronizedCommand(api::synchronized_command::Request {
                arm_command: Some(api::arm_command::Request {
                    command: Some(api::arm_command::request::Command::ArmCartesianCommand(
                        api::arm_cartesian_command::Request {
                            root_frame_name: "body".into(),
                            pose_trajectory_in_task: Some(api::Se3Trajectory {
                                points: vec![api::Se3TrajectoryPoint {
                                    pose: Some(convert::se3(&target)),
                                    velocity: None,
                                    time_since_reference: Some(convert::duration(1.0)),
                                }],
                                ..Default::default()
                            }),
                            ..Default::default()
                        },
                    )),
                    params: None,
                }),
                ..Default::default()
            }),
            &clock,
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(arm.status, api::robot_command_response::Status::Ok as i32);
    let mut complete = false;
    for _ in 0..200 {
        let f = c
            .command
            .robot_command_feedback(api::RobotCommandFeedbackRequest {
                header: header(),
                robot_command_id: arm.robot_command_id,
            })
            .await
            .unwrap()
            .into_inner();
        let Some(api::robot_command_feedback::Command::SynchronizedFeedback(s)) =
            f.feedback.and_then(|f| f.command)
        else {
            panic!("synchronized feedback")
        };
        if let Some(api::arm_command::feedback::Feedback::ArmCartesianFeedback(a)) =
            s.arm_command_feedback.and_then(|a| a.feedback)
        {
            if a.status == api::arm_cartesian_command::feedback::Status::TrajectoryComplete as i32 {
                complete = true;
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(complete);
    let t_base_hand = running.shared.model().driver.robot.t_base_hand;
    let want = Pose::translation(0.0, 0.0, kitpick_spot_sim::model::BODY_HEIGHT) * target;
    assert!((t_base_hand.translation.vector - want.translation.vector).norm() < 1e-6);

    // Someone takes the lease: our next command is refused as OLDER.
    let token_b = login(addr, &ca, "secret").await.unwrap();
    let mut other = clients(addr, &ca, &token_b).await;
    let taken = other
        .lease
        .take_lease(api::TakeLeaseRequest {
            header: header(),
            resource: "body".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(taken.status, api::take_lease_response::Status::Ok as i32);
    let refused = c
        .command
        .robot_command(command(
            next(),
            mobility(api::mobility_command::request::Command::StopRequest(
                Default::default(),
            )),
            &clock,
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        refused.lease_use_result.unwrap().status,
        api::lease_use_result::Status::Older as i32
    );

    running.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_get_errors_not_crashes() {
    let dir = tmp("bad");
    let running = kitpick_spot_sim::start(config(&dir, 0.0)).await.unwrap();
    let addr = running.addr;
    let ca = std::fs::read_to_string(dir.join("ca.pem")).unwrap();
    let token = login(addr, &ca, "secret").await.unwrap();
    let mut c = clients(addr, &ca, &token).await;

    // No header: INVALID_REQUEST in the response header.
    let r = c
        .state
        .get_robot_state(api::RobotStateRequest { header: None })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        r.header.unwrap().error.unwrap().code,
        api::common_error::Code::InvalidRequest as i32
    );
    // A command without lease, without command, with a zero quaternion, in an unknown frame.
    let r = c
        .command
        .robot_command(api::RobotCommandRequest {
            header: header(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        r.lease_use_result.unwrap().status,
        api::lease_use_result::Status::InvalidLease as i32
    );
    let lease = acquire_body(&mut c).await.lease.unwrap();
    let r = c
        .command
        .robot_command(api::RobotCommandRequest {
            header: header(),
            lease: sub(&lease, 1),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        r.status,
        api::robot_command_response::Status::InvalidRequest as i32
    );
    // Motors off: a stand is refused with NOT_POWERED_ON.
    let stand = api::RobotCommand {
        command: Some(api::robot_command::Command::SynchronizedCommand(
            api::synchronized_command::Request {
                mobility_command: Some(api::mobility_command::Request {
                    command: Some(api::mobility_command::request::Command::StandRequest(
                        Default::default(),
                    )),
                    params: None,
                }),
                ..Default::default()
            },
        )),
    };
    let r = c
        .command
        .robot_command(api::RobotCommandRequest {
            header: header(),
            lease: sub(&lease, 2),
            command: Some(stand),
            clock_identifier: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        r.status,
        api::robot_command_response::Status::NotPoweredOn as i32
    );
    // Unknown command and power ids, unknown image source, too many image requests.
    let r = c
        .command
        .robot_command_feedback(api::RobotCommandFeedbackRequest {
            header: header(),
            robot_command_id: 987_654,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        r.header.unwrap().error.unwrap().code,
        api::common_error::Code::InvalidRequest as i32
    );
    let r = c
        .image
        .get_image(api::GetImageRequest {
            header: header(),
            image_requests: vec![api::ImageRequest {
                image_source_name: "nope".into(),
                ..Default::default()
            }],
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        r.image_responses[0].status,
        api::image_response::Status::UnknownCamera as i32
    );
    let r = c
        .image
        .get_image(api::GetImageRequest {
            header: header(),
            image_requests: vec![Default::default(); 1000],
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        r.header.unwrap().error.unwrap().code,
        api::common_error::Code::InvalidRequest as i32
    );
    // A 40 MB request (under Spot's 100 MiB limit) is accepted.
    let mut big = header().unwrap();
    big.client_name = "x".repeat(40 << 20);
    let r = api::robot_state_service_client::RobotStateServiceClient::with_interceptor(
        channel(addr, &ca, "state.spot.robot").await,
        bearer(&token),
    )
    .max_decoding_message_size(kitpick_spot_sim::MAX_MESSAGE_SIZE)
    .max_encoding_message_size(kitpick_spot_sim::MAX_MESSAGE_SIZE)
    .get_robot_state(api::RobotStateRequest { header: Some(big) })
    .await
    .unwrap()
    .into_inner();
    assert!(ok(&r.header));
    // Garbage bytes on the wire: a gRPC error, and the server still answers.
    let raw = channel(addr, &ca, "state.spot.robot").await;
    let mut grpc = tonic::client::Grpc::new(raw);
    grpc.ready().await.unwrap();
    let path = tonic::codegen::http::uri::PathAndQuery::from_static(
        "/bosdyn.api.RobotStateService/GetRobotState",
    );
    let mut req = tonic::Request::new(Garbage(vec![0xff; 64]));
    req.metadata_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    let e = grpc
        .unary::<_, api::RobotStateResponse, _>(req, path, GarbageCodec)
        .await
        .unwrap_err();
    assert_ne!(e.code(), tonic::Code::Ok);
    let r = c
        .state
        .get_robot_state(api::RobotStateRequest { header: header() })
        .await
        .unwrap()
        .into_inner();
    assert!(ok(&r.header));
    running.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// A client that goes away in the middle leaves the served robot answering
/// others, and safe: a TLS handshake cut short, a connection that never
/// says a word, an image request dropped while it renders, and then the
/// whole client gone with the lease, the motors on and its E-Stop
/// keep-alive: the E-Stop it no longer checks in cuts the motors, and its
/// lease goes stale, so the next client can acquire it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_vanishes_leaves_the_robot_serving_and_safe() {
    use std::io::Write;
    let dir = tmp("vanish");
    let mut cfg = config(&dir, 0.0);
    cfg.lease_stale_after = Duration::from_millis(500);
    let running = kitpick_spot_sim::start(cfg).await.unwrap();
    let addr = running.addr;
    let ca = std::fs::read_to_string(dir.join("ca.pem")).unwrap();
    // Half a TLS ClientHello, then gone; and a connection left open, silent.
    {
        let mut cut = std::net::TcpStream::connect(addr).unwrap();
        cut.write_all(&[0x16, 0x03, 0x01, 0x02, 0x00, 0x01, 0x00])
            .unwrap();
    }
    let _silent = std::net::TcpStream::connect(addr).unwrap();

    // The client that will vanish: lease, E-Stop kept alive, motors on.
    let token = login(addr, &ca, "secret").await.unwrap();
    let mut c = clients(addr, &ca, &token).await;
    let lease = acquire_body(&mut c).await.lease.unwrap();
    const ESTOP_TIMEOUT: Duration = Duration::from_secs(3);
    let (endpoint, challenge) = estop_setup(&mut c, ESTOP_TIMEOUT.as_secs_f64()).await;
    // When the last check-in the robot answered was sent.
    let checked_in = std::sync::Arc::new(std::sync::Mutex::new(std::time::Instant::now()));
    let mut estop = c.estop.clone();
    let last = checked_in.clone();
    let keep_alive = tokio::spawn(async move {
        let mut challenge = challenge;
        loop {
            tokio::time::sleep(Duration::from_millis(200)).await;
            let sent = std::time::Instant::now();
            let r = estop
                .estop_check_in(api::EstopCheckInRequest {
                    header: header(),
                    endpoint: Some(endpoint.clone()),
                    challenge,
                    response: !challenge,
                    stop_level: api::EstopStopLevel::EstopLevelNone as i32,
                })
                .await
                .unwrap()
                .into_inner();
            assert_eq!(r.status, api::estop_check_in_response::Status::Ok as i32);
            *last.lock().unwrap() = sent;
            challenge = r.challenge;
        }
    });
    assert!(power_on(&mut c, sub(&lease, 1)).await, "motors on");
    // Six full images asked for and dropped while they render.
    let sources = [
        "hand_image",
        "frontleft_fisheye_image",
        "frontright_fisheye_image",
        "left_fisheye_image",
        "right_fisheye_image",
        "back_fisheye_image",
    ];
    let images = c.image.get_image(api::GetImageRequest {
        header: header(),
        image_requests: sources
            .iter()
            .map(|s| api::ImageRequest {
                image_source_name: s.to_string(),
                ..Default::default()
            })
            .collect(),
    });
    assert!(
        tokio::time::timeout(Duration::from_millis(2), images)
            .await
            .is_err(),
        "six images rendered in 2 ms"
    );
    // Gone: its keep-alive and every channel.
    keep_alive.abort();
    assert!(
        keep_alive.await.unwrap_err().is_cancelled(),
        "the keep-alive failed"
    );
    drop(c);
    let gone = std::time::Instant::now();

    // Another client is served at once, and sees the robot stop.
    let quick = Duration::from_secs(20);
    let token = tokio::time::timeout(quick, login(addr, &ca, "secret"))
        .await
        .expect("login answered")
        .unwrap();
    let mut d = clients(addr, &ca, &token).await;
    let motors = |r: &api::RobotStateResponse| {
        r.robot_state
            .as_ref()
            .and_then(|s| s.power_state.as_ref())
            .map(|p| p.motor_power_state)
    };
    let estopped = |r: &api::RobotStateResponse| {
        r.robot_state.as_ref().is_some_and(|s| {
            s.estop_states
                .iter()
                .any(|e| e.state == api::e_stop_state::State::Estopped as i32)
        })
    };
    let mut stopped = None;
    while gone.elapsed() < quick {
        let r = tokio::time::timeout(
            quick,
            d.state
                .get_robot_state(api::RobotStateRequest { header: header() }),
        )
        .await
        .expect("robot state answered")
        .unwrap()
        .into_inner();
        assert!(ok(&r.header));
        if estopped(&r) && motors(&r) == Some(kitpick_spot_api::spot::motor_power::OFF) {
            stopped = Some(gone.elapsed());
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let stopped = stopped.expect("the E-Stop cut the motors");
    // Not before the endpoint's 1.5 s without a check-in (the last one was
    // at most 0.2 s before the client went).
    assert!(
        stopped > Duration::from_millis(1200),
        "cut after {stopped:?}"
    );
    // The lease is stale by now: the next client acquires it.
    let r = acquire_body(&mut d).await;
    assert_eq!(
        r.status,
        api::acquire_lease_response::Status::Ok as i32,
        "{r:?}"
    );
    running.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// Raw bytes sent as a request body.
struct Garbage(Vec<u8>);

#[derive(Default)]
struct GarbageCodec;

struct GarbageEncoder;
struct RobotStateDecoder;

impl tonic::codec::Codec for GarbageCodec {
    type Encode = Garbage;
    type Decode = api::RobotStateResponse;
    type Encoder = GarbageEncoder;
    type Decoder = RobotStateDecoder;
    fn encoder(&mut self) -> Self::Encoder {
        GarbageEncoder
    }
    fn decoder(&mut self) -> Self::Decoder {
        RobotStateDecoder
    }
}

impl tonic::codec::Encoder for GarbageEncoder {
    type Item = Garbage;
    type Error = tonic::Status;
    fn encode(
        &mut self,
        item: Garbage,
        dst: &mut tonic::codec::EncodeBuf<'_>,
    ) -> Result<(), tonic::Status> {
        use bytes::BufMut;
        dst.put_slice(&item.0);
        Ok(())
    }
}

impl tonic::codec::Decoder for RobotStateDecoder {
    type Item = api::RobotStateResponse;
    type Error = tonic::Status;
    fn decode(
        &mut self,
        src: &mut tonic::codec::DecodeBuf<'_>,
    ) -> Result<Option<Self::Item>, tonic::Status> {
        use prost::Message;
        api::RobotStateResponse::decode(src)
            .map(Some)
            .map_err(|e| tonic::Status::internal(e.to_string()))
    }
}
