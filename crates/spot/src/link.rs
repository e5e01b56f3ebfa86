//! The connection to a Spot: start-up, background keep-alives, and the
//! robot interface over it.

use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use image::GrayImage;
use kitpick_cloud::PointCloud;
use kitpick_geometry::{PinholeIntrinsics, Pose};
use kitpick_robot::{
    CameraId, Capture, DepthFrame, Frame, GreyFrame, GripperState, Robot, RobotError, RobotState,
};
use kitpick_spot_api::client::{self, Authed, Bearer};
use kitpick_spot_api::{api, convert, spot};
use tokio::runtime::Runtime;

use crate::clock::{ClockEstimate, Round};
use crate::url::SpotUrl;

/// Longest wait for one RPC before the robot counts as unreachable.
const RPC_TIMEOUT: Duration = Duration::from_secs(1);
/// How far ahead a base velocity command ends, robot seconds: the base
/// stops by itself this soon after the mission stops commanding.
pub const VELOCITY_HOLD: f64 = 0.6;
/// Period of the time sync rounds, wall seconds.
const TIME_SYNC_PERIOD: Duration = Duration::from_millis(250);
/// Period of the lease retains, wall seconds.
const LEASE_RETAIN_PERIOD: Duration = Duration::from_secs(1);
/// The token is renewed this long after it was issued (the SDK's hour).
const TOKEN_REFRESH: Duration = Duration::from_secs(3600);
/// Hand speed assumed for the trajectory's timing, m/s (the robot limits it anyway).
const HAND_SPEED: f64 = 0.5;

/// Who keeps the E-Stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EstopMode {
    /// kitpick registers an E-Stop endpoint and checks in; if kitpick goes
    /// quiet for `timeout` seconds the robot cuts its motors.
    SelfManaged {
        /// The endpoint's timeout, seconds.
        timeout: f64,
    },
    /// The site runs its own E-Stop client; kitpick only checks it is released.
    External,
}

/// How to reach and start the robot.
#[derive(Debug, Clone)]
pub struct SpotConfig {
    /// The robot.
    pub url: SpotUrl,
    /// The robot's CA certificate, PEM.
    pub ca_pem: String,
    /// User name.
    pub user: String,
    /// Password (from the environment, never the command line).
    pub password: String,
    /// Client name in request headers and the lease.
    pub client_name: String,
    /// Take the lease from whoever holds it.
    pub take_lease: bool,
    /// E-Stop.
    pub estop: EstopMode,
}

/// A start-up step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Reaching the robot.
    Connect,
    /// Logging in.
    Authenticate,
    /// Reading the service directory.
    Directory,
    /// Synchronising clocks.
    TimeSync,
    /// E-Stop endpoint or external E-Stop.
    Estop,
    /// Acquiring the lease.
    Lease,
    /// Powering the motors on.
    PowerOn,
    /// Standing up.
    Stand,
    /// Unstowing the arm.
    ArmUnstow,
    /// Reading the robot's state.
    State,
    /// Capturing images.
    Images,
}

impl std::fmt::Display for Step {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Step::Connect => "connect",
            Step::Authenticate => "authenticate",
            Step::Directory => "directory",
            Step::TimeSync => "time sync",
            Step::Estop => "E-Stop",
            Step::Lease => "lease",
            Step::PowerOn => "power on",
            Step::Stand => "stand",
            Step::ArmUnstow => "arm unstow",
            Step::State => "robot state",
            Step::Images => "images",
        })
    }
}

/// A start-up step that failed: the robot refused, or could not be reached.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{step}: {message}")]
pub struct StartError {
    /// The step.
    pub step: Step,
    /// What happened.
    pub message: String,
}

fn start_err(step: Step) -> impl Fn(String) -> StartError {
    move |message| StartError { step, message }
}

/// Responses carrying Spot's common header.
trait Headed {
    fn header(&self) -> Option<&api::ResponseHeader>;
}

macro_rules! headed {
    ($($t:ty),* $(,)?) => {
        $(impl Headed for $t {
            fn header(&self) -> Option<&api::ResponseHeader> {
                self.header.as_ref()
            }
        })*
    };
}

headed!(
    api::GetAuthTokenResponse,
    api::ListServiceEntriesResponse,
    api::RobotIdResponse,
    api::TimeSyncUpdateResponse,
    api::GetEstopConfigResponse,
    api::SetEstopConfigResponse,
    api::RegisterEstopEndpointResponse,
    api::EstopCheckInResponse,
    api::GetEstopSystemStatusResponse,
    api::AcquireLeaseResponse,
    api::TakeLeaseResponse,
    api::ReturnLeaseResponse,
    api::RetainLeaseResponse,
    api::PowerCommandResponse,
    api::PowerCommandFeedbackResponse,
    api::RobotStateResponse,
    api::RobotCommandResponse,
    api::RobotCommandFeedbackResponse,
    api::ListImageSourcesResponse,
    api::GetImageResponse,
);

/// One RPC with the timeout; errors as text naming the call.
async fn rpc<T: Headed>(
    what: &str,
    fut: impl Future<Output = Result<tonic::Response<T>, tonic::Status>>,
) -> Result<T, String> {
    let r = match tokio::time::timeout(RPC_TIMEOUT, fut).await {
        Err(_) => {
            return Err(format!(
                "{what}: no answer within {} s",
                RPC_TIMEOUT.as_secs_f64()
            ))
        }
        Ok(Err(s)) => {
            return Err(match s.code() {
                tonic::Code::Unauthenticated => {
                    format!("{what}: not authenticated ({})", s.message())
                }
                tonic::Code::Unavailable => format!("{what}: robot unreachable ({})", s.message()),
                _ => format!("{what}: {} ({:?})", s.message(), s.code()),
            })
        }
        Ok(Ok(r)) => r.into_inner(),
    };
    match r.header().and_then(|h| h.error.as_ref()) {
        Some(e) if e.code == api::common_error::Code::Ok as i32 => Ok(r),
        Some(e) => Err(format!("{what}: {} (error code {})", e.message, e.code)),
        None => Err(format!("{what}: the response has no header")),
    }
}

#[derive(Clone)]
struct Clients {
    time: api::time_sync_service_client::TimeSyncServiceClient<Authed>,
    estop: api::estop_service_client::EstopServiceClient<Authed>,
    lease: api::lease_service_client::LeaseServiceClient<Authed>,
    power: api::power_service_client::PowerServiceClient<Authed>,
    state: api::robot_state_service_client::RobotStateServiceClient<Authed>,
    command: api::robot_command_service_client::RobotCommandServiceClient<Authed>,
    image: api::image_service_client::ImageServiceClient<Authed>,
    auth: api::auth_service_client::AuthServiceClient<tonic::transport::Channel>,
}

/// What the driver and its background tasks share.
struct Link {
    clock: Mutex<ClockEstimate>,
    clock_id: Mutex<String>,
    lease: Mutex<Option<api::Lease>>,
    fault: Mutex<Option<String>>,
    stop: AtomicBool,
    client_name: String,
    bearer: Bearer,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Link {
    fn header(&self) -> Option<api::RequestHeader> {
        client::header(&self.client_name, client::unix_now())
    }

    fn robot_now(&self) -> f64 {
        let now = client::unix_now();
        lock(&self.clock).robot_time(now).unwrap_or(now)
    }

    /// The first fault wins: it is what went wrong first.
    fn set_fault(&self, why: String) {
        let mut f = lock(&self.fault);
        if f.is_none() {
            *f = Some(why);
        }
    }

    /// The lease for the next command (its last sequence number advanced, as the SDK's wallet does).
    fn next_lease(&self) -> Option<api::Lease> {
        let mut l = lock(&self.lease);
        let lease = l.as_mut()?;
        if let Some(last) = lease.sequence.last_mut() {
            *last += 1;
        }
        Some(lease.clone())
    }

    fn current_lease(&self) -> Option<api::Lease> {
        lock(&self.lease).clone()
    }
}

async fn time_sync_round(c: &mut Clients, link: &Link) -> Result<(), String> {
    let clock_identifier = lock(&link.clock_id).clone();
    let client_tx = client::unix_now();
    let r = rpc(
        "time sync",
        c.time.time_sync_update(api::TimeSyncUpdateRequest {
            header: client::header(&link.client_name, client_tx),
            previous_round_trip: None,
            clock_identifier,
        }),
    )
    .await?;
    let client_rx = client::unix_now();
    let h = r.header.as_ref();
    let t = |ts: Option<&prost_types::Timestamp>| ts.and_then(convert::seconds);
    let (Some(server_rx), Some(server_tx)) = (
        t(h.and_then(|h| h.request_received_timestamp.as_ref())),
        t(h.and_then(|h| h.response_timestamp.as_ref())),
    ) else {
        return Err("time sync: the robot sent no timestamps".into());
    };
    lock(&link.clock).add(Round {
        client_tx,
        server_rx,
        server_tx,
        client_rx,
    });
    *lock(&link.clock_id) = r.clock_identifier;
    Ok(())
}

/// The driver.
pub struct SpotRobot {
    /// Shut down with a timeout on drop (a dropped runtime would wait for
    /// the channels' reconnect attempts to a robot that is gone).
    rt: std::mem::ManuallyDrop<Runtime>,
    c: Clients,
    link: Arc<Link>,
    robot_id: String,
    /// Robot clock when the driver was ready (the mission's time 0).
    start: f64,
    arm_command: Option<u32>,
    sources: HashMap<String, api::ImageSource>,
    estop_endpoint: Option<api::EstopEndpoint>,
    closed: bool,
}

fn runtime() -> Result<Runtime, StartError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("spot-driver")
        .enable_all()
        .build()
        .map_err(|e| StartError {
            step: Step::Connect,
            message: format!("cannot start the async runtime: {e}"),
        })
}

/// Authenticates, reads the directory and opens a channel per authority.
async fn open(
    config: &SpotConfig,
) -> Result<(Clients, Bearer, String, HashMap<String, String>), StartError> {
    let address = config.url.address();
    let chan = |authority: String| {
        let address = address.clone();
        let ca = config.ca_pem.clone();
        async move {
            client::channel(&address, &ca, &authority)
                .await
                .map_err(|e| format!("cannot reach {} as {authority}: {e}", config.url))
        }
    };
    let auth_channel = chan("auth.spot.robot".into())
        .await
        .map_err(start_err(Step::Connect))?;
    let mut auth = api::auth_service_client::AuthServiceClient::new(auth_channel);
    let r = rpc(
        "GetAuthToken",
        auth.get_auth_token(api::GetAuthTokenRequest {
            header: client::header(&config.client_name, client::unix_now()),
            username: config.user.clone(),
            password: config.password.clone(),
            token: String::new(),
        }),
    )
    .await
    .map_err(start_err(Step::Authenticate))?;
    use api::get_auth_token_response::Status as A;
    match A::try_from(r.status) {
        Ok(A::Ok) => {}
        Ok(A::InvalidLogin) => {
            return Err(StartError {
                step: Step::Authenticate,
                message: format!(
                    "the robot refused user '{}' with this password",
                    config.user
                ),
            })
        }
        Ok(A::TemporarilyLockedOut) => {
            return Err(StartError {
                step: Step::Authenticate,
                message: "the robot has locked this user out for now (too many failed logins)"
                    .into(),
            })
        }
        _ => {
            return Err(StartError {
                step: Step::Authenticate,
                message: format!("login failed (status {})", r.status),
            })
        }
    }
    let bearer = Bearer::new(&r.token);
    let dir_channel = chan("api.spot.robot".into())
        .await
        .map_err(start_err(Step::Connect))?;
    let mut dir = api::directory_service_client::DirectoryServiceClient::with_interceptor(
        dir_channel,
        bearer.clone(),
    );
    let entries = rpc(
        "ListServiceEntries",
        dir.list_service_entries(api::ListServiceEntriesRequest {
            header: client::header(&config.client_name, client::unix_now()),
        }),
    )
    .await
    .map_err(start_err(Step::Directory))?;
    let authorities: HashMap<String, String> = entries
        .service_entries
        .iter()
        .map(|e| (e.name.clone(), e.authority.clone()))
        .collect();
    let mut channels: HashMap<String, tonic::transport::Channel> = HashMap::new();
    let get = |name: &str| {
        authorities
            .get(name)
            .filter(|a| !a.is_empty())
            .cloned()
            .ok_or_else(|| StartError {
                step: Step::Directory,
                message: format!("the robot lists no '{name}' service"),
            })
    };
    let names = [
        "time-sync",
        "estop",
        "lease",
        "power",
        "robot-state",
        "robot-command",
        "image",
        "robot-id",
    ];
    let mut by_name = HashMap::new();
    for n in names {
        let authority = if n == "robot-id" {
            authorities
                .get(n)
                .cloned()
                .unwrap_or_else(|| "id.spot.robot".into())
        } else {
            get(n)?
        };
        if !channels.contains_key(&authority) {
            let ch = chan(authority.clone())
                .await
                .map_err(start_err(Step::Connect))?;
            channels.insert(authority.clone(), ch);
        }
        by_name.insert(n, channels[&authority].clone());
    }
    let with = |n: &str| by_name[n].clone();
    let c = Clients {
        time: api::time_sync_service_client::TimeSyncServiceClient::with_interceptor(
            with("time-sync"),
            bearer.clone(),
        ),
        estop: api::estop_service_client::EstopServiceClient::with_interceptor(
            with("estop"),
            bearer.clone(),
        ),
        lease: api::lease_service_client::LeaseServiceClient::with_interceptor(
            with("lease"),
            bearer.clone(),
        ),
        power: api::power_service_client::PowerServiceClient::with_interceptor(
            with("power"),
            bearer.clone(),
        ),
        state: api::robot_state_service_client::RobotStateServiceClient::with_interceptor(
            with("robot-state"),
            bearer.clone(),
        ),
        command: api::robot_command_service_client::RobotCommandServiceClient::with_interceptor(
            with("robot-command"),
            bearer.clone(),
        ),
        image: api::image_service_client::ImageServiceClient::with_interceptor(
            with("image"),
            bearer.clone(),
        )
        .max_decoding_message_size(client::MAX_MESSAGE_SIZE),
        auth,
    };
    let mut id = api::robot_id_service_client::RobotIdServiceClient::new(with("robot-id"));
    let robot_id = rpc(
        "GetRobotId",
        id.get_robot_id(api::RobotIdRequest {
            header: client::header(&config.client_name, client::unix_now()),
        }),
    )
    .await
    .ok()
    .and_then(|r| r.robot_id)
    .map(|r| {
        if r.nickname.is_empty() {
            r.serial_number
        } else {
            r.nickname
        }
    })
    .unwrap_or_else(|| config.url.host.clone());
    Ok((c, bearer, robot_id, authorities))
}

/// What `kitpick robot check` found.
#[derive(Debug, Clone)]
pub struct CheckReport {
    /// Robot nickname or serial number.
    pub robot_id: String,
    /// Service name → authority.
    pub services: Vec<(String, String)>,
    /// Robot clock minus ours, seconds, and the round trip, seconds.
    pub clock_skew: f64,
    /// Last time sync round trip, seconds.
    pub round_trip: f64,
    /// Motor power state and E-Stop.
    pub power: String,
    /// Per image source: name, columns, rows, fx, fy, cx, cy, depth scale, and the capture's outcome.
    pub cameras: Vec<(String, i32, i32, [f64; 4], f64, String)>,
}

impl SpotRobot {
    /// `kitpick robot check`: the read-only steps (authenticate, directory,
    /// time sync, state, one image from each camera). Moves nothing.
    pub fn check(config: &SpotConfig) -> Result<CheckReport, StartError> {
        let rt = runtime()?;
        rt.block_on(async {
            let (mut c, bearer, robot_id, authorities) = open(config).await?;
            let link = Link {
                clock: Mutex::new(ClockEstimate::default()),
                clock_id: Mutex::new(String::new()),
                lease: Mutex::new(None),
                fault: Mutex::new(None),
                stop: AtomicBool::new(false),
                client_name: config.client_name.clone(),
                bearer,
            };
            for _ in 0..5 {
                time_sync_round(&mut c, &link)
                    .await
                    .map_err(start_err(Step::TimeSync))?;
            }
            let clock = lock(&link.clock).clone();
            let state = rpc(
                "GetRobotState",
                c.state.get_robot_state(api::RobotStateRequest {
                    header: link.header(),
                }),
            )
            .await
            .map_err(start_err(Step::State))?;
            let rs = state.robot_state.unwrap_or_default();
            let power = format!(
                "motor power {}, E-Stop {}",
                match rs.power_state.as_ref().map(|p| p.motor_power_state) {
                    Some(spot::motor_power::ON) => "on",
                    Some(spot::motor_power::OFF) => "off",
                    Some(spot::motor_power::POWERING_ON) => "powering on",
                    Some(spot::motor_power::POWERING_OFF) => "powering off",
                    _ => "unknown",
                },
                if rs
                    .estop_states
                    .iter()
                    .any(|e| e.state == api::e_stop_state::State::Estopped as i32)
                {
                    "engaged"
                } else {
                    "released"
                }
            );
            let sources = rpc(
                "ListImageSources",
                c.image.list_image_sources(api::ListImageSourcesRequest {
                    header: link.header(),
                }),
            )
            .await
            .map_err(start_err(Step::Images))?
            .image_sources;
            let mut cameras = Vec::new();
            for s in &sources {
                let k = match s.camera_models.as_ref() {
                    Some(api::image_source::CameraModels::Pinhole(p)) => p.intrinsics.as_ref(),
                    _ => None,
                };
                let f = k.and_then(|k| k.focal_length).unwrap_or_default();
                let pp = k.and_then(|k| k.principal_point).unwrap_or_default();
                let got = rpc(
                    "GetImage",
                    c.image.get_image(api::GetImageRequest {
                        header: link.header(),
                        image_requests: vec![api::ImageRequest {
                            image_source_name: s.name.clone(),
                            quality_percent: 75.0,
                            ..Default::default()
                        }],
                    }),
                )
                .await;
                let outcome = match got {
                    Ok(r) => match r.image_responses.first() {
                        Some(i) if i.status == api::image_response::Status::Ok as i32 => {
                            let img = i.shot.as_ref().and_then(|s| s.image.as_ref());
                            format!("ok, {} bytes", img.map(|i| i.data.len()).unwrap_or(0))
                        }
                        Some(i) => format!("status {}", i.status),
                        None => "no response".into(),
                    },
                    Err(e) => e,
                };
                cameras.push((
                    s.name.clone(),
                    s.cols,
                    s.rows,
                    [f.x, f.y, pp.x, pp.y],
                    s.depth_scale,
                    outcome,
                ));
            }
            let mut services: Vec<(String, String)> = authorities.into_iter().collect();
            services.sort();
            Ok(CheckReport {
                robot_id,
                services,
                clock_skew: clock.skew_at(client::unix_now()).unwrap_or(0.0),
                round_trip: clock.last_round_trip().unwrap_or(0.0),
                power,
                cameras,
            })
        })
    }

    /// Connects and starts the robot up to standing with the arm unstowed.
    pub fn connect(config: &SpotConfig) -> Result<Self, StartError> {
        let rt = runtime()?;
        let (mut c, bearer, robot_id, _) = rt.block_on(open(config))?;
        let link = Arc::new(Link {
            clock: Mutex::new(ClockEstimate::default()),
            clock_id: Mutex::new(String::new()),
            lease: Mutex::new(None),
            fault: Mutex::new(None),
            stop: AtomicBool::new(false),
            client_name: config.client_name.clone(),
            bearer,
        });
        // Time sync, kept running: several rounds now, then a round every period.
        rt.block_on(async {
            for _ in 0..5 {
                time_sync_round(&mut c, &link).await?;
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            Ok::<_, String>(())
        })
        .map_err(start_err(Step::TimeSync))?;
        {
            let (mut c, link) = (c.clone(), link.clone());
            rt.spawn(async move {
                let mut failures = 0;
                while !link.stop.load(Ordering::SeqCst) {
                    tokio::time::sleep(TIME_SYNC_PERIOD).await;
                    match time_sync_round(&mut c, &link).await {
                        Ok(()) => failures = 0,
                        Err(e) => {
                            failures += 1;
                            // Two missed rounds (0.5 s): the link is gone.
                            if failures >= 2 {
                                link.set_fault(format!("connection lost: {e}"));
                            }
                        }
                    }
                }
            });
        }
        let mut robot = SpotRobot {
            rt: std::mem::ManuallyDrop::new(rt),
            c,
            link,
            robot_id,
            start: 0.0,
            arm_command: None,
            sources: HashMap::new(),
            estop_endpoint: None,
            closed: false,
        };
        robot.estop(config.estop)?;
        robot.lease(config.take_lease)?;
        robot.keep_alive();
        robot.power_on()?;
        robot.stand()?;
        robot.unstow()?;
        let sources = robot
            .rt
            .block_on(rpc(
                "ListImageSources",
                robot
                    .c
                    .image
                    .clone()
                    .list_image_sources(api::ListImageSourcesRequest {
                        header: robot.link.header(),
                    }),
            ))
            .map_err(start_err(Step::Images))?;
        robot.sources = sources
            .image_sources
            .into_iter()
            .map(|s| (s.name.clone(), s))
            .collect();
        robot.start = robot.link.robot_now();
        Ok(robot)
    }

    fn estop(&mut self, mode: EstopMode) -> Result<(), StartError> {
        let link = self.link.clone();
        let mut c = self.c.clone();
        let e = start_err(Step::Estop);
        match mode {
            EstopMode::External => {
                let r = self
                    .rt
                    .block_on(rpc(
                        "GetEstopSystemStatus",
                        c.estop
                            .get_estop_system_status(api::GetEstopSystemStatusRequest {
                                header: link.header(),
                            }),
                    ))
                    .map_err(&e)?;
                let status = r.status.unwrap_or_default();
                if status.stop_level != api::EstopStopLevel::EstopLevelNone as i32 {
                    return Err(e(format!(
                        "the E-Stop is not released ({})",
                        status.stop_level_details
                    )));
                }
                Ok(())
            }
            EstopMode::SelfManaged { timeout } => {
                let endpoint = self.rt.block_on(async {
                    let cfg = rpc(
                        "GetEstopConfig",
                        c.estop.get_estop_config(api::GetEstopConfigRequest { header: link.header(), target_config_id: String::new() }),
                    )
                    .await?;
                    let wanted = api::EstopEndpoint {
                        role: "PDB_rooted".into(),
                        name: link.client_name.clone(),
                        timeout: Some(convert::duration(timeout)),
                        ..Default::default()
                    };
                    let set = rpc(
                        "SetEstopConfig",
                        c.estop.set_estop_config(api::SetEstopConfigRequest {
                            header: link.header(),
                            config: Some(api::EstopConfig { endpoints: vec![wanted], unique_id: String::new() }),
                            target_config_id: cfg.active_config.map(|c| c.unique_id).unwrap_or_default(),
                        }),
                    )
                    .await?;
                    if set.status != api::set_estop_config_response::Status::Success as i32 {
                        return Err(if set.status == api::set_estop_config_response::Status::MotorsOn as i32 {
                            "the motors are on: another client drives the robot; power it off first".to_string()
                        } else {
                            format!("the robot refused the E-Stop configuration (status {})", set.status)
                        });
                    }
                    let active = set.active_config.unwrap_or_default();
                    let slot = active.endpoints.first().cloned().ok_or("the robot kept no E-Stop endpoint")?;
                    let reg = rpc(
                        "RegisterEstopEndpoint",
                        c.estop.register_estop_endpoint(api::RegisterEstopEndpointRequest {
                            header: link.header(),
                            target_endpoint: Some(api::EstopEndpoint { role: slot.role.clone(), ..Default::default() }),
                            target_config_id: active.unique_id.clone(),
                            new_endpoint: Some(slot.clone()),
                        }),
                    )
                    .await?;
                    if reg.status != api::register_estop_endpoint_response::Status::Success as i32 {
                        return Err(format!("the robot refused the E-Stop endpoint (status {})", reg.status));
                    }
                    Ok(reg.new_endpoint.unwrap_or(slot))
                });
                let endpoint = endpoint.map_err(&e)?;
                // First check-in (no challenge yet), then the answered one.
                let first = self
                    .rt
                    .block_on(estop_check_in(&mut c, &link, &endpoint, 0))
                    .map_err(&e)?;
                let second = self
                    .rt
                    .block_on(estop_check_in(&mut c, &link, &endpoint, first.challenge))
                    .map_err(&e)?;
                if second.status != api::estop_check_in_response::Status::Ok as i32 {
                    return Err(e(format!(
                        "the E-Stop check-in was refused (status {})",
                        second.status
                    )));
                }
                self.estop_endpoint = Some(endpoint.clone());
                // Keep checking in at a third of the timeout.
                let period = Duration::from_secs_f64((timeout / 3.0).max(0.05));
                let mut challenge = second.challenge;
                self.rt.spawn(async move {
                    while !link.stop.load(Ordering::SeqCst) {
                        tokio::time::sleep(period).await;
                        if link.stop.load(Ordering::SeqCst) {
                            break;
                        }
                        match estop_check_in(&mut c, &link, &endpoint, challenge).await {
                            Ok(r)
                                if r.status == api::estop_check_in_response::Status::Ok as i32 =>
                            {
                                challenge = r.challenge
                            }
                            Ok(r) => {
                                challenge = r.challenge;
                                link.set_fault(format!(
                                    "E-Stop check-in refused (status {})",
                                    r.status
                                ));
                            }
                            Err(err) => link.set_fault(format!("E-Stop check-in failed: {err}")),
                        }
                    }
                });
                Ok(())
            }
        }
    }

    fn lease(&mut self, take: bool) -> Result<(), StartError> {
        let link = self.link.clone();
        let mut c = self.c.clone();
        let e = start_err(Step::Lease);
        let lease = self
            .rt
            .block_on(async {
                let a = rpc(
                    "AcquireLease",
                    c.lease.acquire_lease(api::AcquireLeaseRequest {
                        header: link.header(),
                        resource: "body".into(),
                    }),
                )
                .await?;
                use api::acquire_lease_response::Status as S;
                if a.status == S::Ok as i32 {
                    return Ok(a.lease);
                }
                if a.status == S::ResourceAlreadyClaimed as i32 && !take {
                    let owner = a
                        .lease_owner
                        .map(|o| format!("{} ({})", o.client_name, o.user_name))
                        .unwrap_or_default();
                    return Err(format!(
                        "the lease is held by {owner}; --take-lease takes it"
                    ));
                }
                if a.status != S::ResourceAlreadyClaimed as i32 {
                    return Err(format!("the robot refused the lease (status {})", a.status));
                }
                let t = rpc(
                    "TakeLease",
                    c.lease.take_lease(api::TakeLeaseRequest {
                        header: link.header(),
                        resource: "body".into(),
                    }),
                )
                .await?;
                if t.status != api::take_lease_response::Status::Ok as i32 {
                    return Err(format!(
                        "the robot refused to hand over the lease (status {})",
                        t.status
                    ));
                }
                Ok(t.lease)
            })
            .map_err(&e)?
            .ok_or_else(|| e("the robot granted no lease".into()))?;
        if lease.sequence.is_empty() {
            return Err(e("the granted lease has no sequence".into()));
        }
        // Our sub-lease, advanced by one for every command.
        let mut sub = lease;
        sub.sequence.push(0);
        sub.client_names.push(link.client_name.clone());
        *lock(&link.lease) = Some(sub);
        Ok(())
    }

    fn keep_alive(&mut self) {
        let (mut c, link) = (self.c.clone(), self.link.clone());
        self.rt.spawn(async move {
            let mut issued = tokio::time::Instant::now();
            while !link.stop.load(Ordering::SeqCst) {
                tokio::time::sleep(LEASE_RETAIN_PERIOD).await;
                if link.stop.load(Ordering::SeqCst) {
                    break;
                }
                let Some(lease) = link.current_lease() else {
                    break;
                };
                match rpc(
                    "RetainLease",
                    c.lease.retain_lease(api::RetainLeaseRequest {
                        header: link.header(),
                        lease: Some(lease),
                    }),
                )
                .await
                {
                    Ok(r) => {
                        let u = r.lease_use_result.unwrap_or_default();
                        if u.status != api::lease_use_result::Status::Ok as i32 {
                            let by = u.owner.map(|o| o.client_name).filter(|n| !n.is_empty());
                            link.set_fault(format!(
                                "lease lost (status {}{})",
                                u.status,
                                by.map(|b| format!(", now held by {b}")).unwrap_or_default()
                            ));
                        }
                    }
                    Err(e) => link.set_fault(format!("lease retain failed: {e}")),
                }
                if issued.elapsed() > TOKEN_REFRESH {
                    let token = link.bearer.token();
                    if let Ok(r) = rpc(
                        "GetAuthToken",
                        c.auth.get_auth_token(api::GetAuthTokenRequest {
                            header: link.header(),
                            token,
                            ..Default::default()
                        }),
                    )
                    .await
                    {
                        if r.status == api::get_auth_token_response::Status::Ok as i32 {
                            link.bearer.set(&r.token);
                            issued = tokio::time::Instant::now();
                        }
                    }
                }
            }
        });
    }

    fn power_on(&mut self) -> Result<(), StartError> {
        let e = start_err(Step::PowerOn);
        let link = self.link.clone();
        let mut c = self.c.clone();
        self.rt
            .block_on(async {
                let r = rpc(
                    "PowerCommand",
                    c.power.power_command(api::PowerCommandRequest {
                        header: link.header(),
                        lease: link.next_lease(),
                        request: spot::REQUEST_ON_MOTORS,
                    }),
                )
                .await?;
                check_lease(r.lease_use_result.as_ref())?;
                use api::PowerCommandStatus as P;
                let mut status = r.status;
                let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
                loop {
                    match P::try_from(status) {
                        Ok(P::StatusSuccess) => return Ok(()),
                        Ok(P::StatusInProgress) => {}
                        Ok(P::StatusEstopped) => {
                            return Err("the E-Stop is not released".to_string())
                        }
                        Ok(P::StatusFaulted) => return Err("the motors are faulted".to_string()),
                        Ok(other) => {
                            return Err(format!(
                                "the robot refused to power on ({})",
                                other.as_str_name()
                            ))
                        }
                        Err(_) => {
                            return Err(format!("the robot refused to power on (status {status})"))
                        }
                    }
                    if tokio::time::Instant::now() > deadline {
                        return Err("the motors did not come on within 20 s".into());
                    }
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    status = rpc(
                        "PowerCommandFeedback",
                        c.power
                            .power_command_feedback(api::PowerCommandFeedbackRequest {
                                header: link.header(),
                                power_command_id: r.power_command_id,
                            }),
                    )
                    .await?
                    .status;
                }
            })
            .map_err(e)
    }

    /// Sends a robot command; returns its id.
    /// Runs a call unless the link has already failed (then it fails at
    /// once instead of waiting out its timeout); a failure is the link's fault.
    /// While closing, calls are tried regardless.
    fn guarded<T>(&self, f: impl FnOnce() -> Result<T, String>) -> Result<T, String> {
        if !self.closed {
            if let Some(fault) = self.fault() {
                return Err(fault);
            }
        }
        f().inspect_err(|e| self.link.set_fault(e.clone()))
    }

    fn command(&self, command: api::robot_command::Command) -> Result<u32, String> {
        self.guarded(|| self.command_once(command))
    }

    fn command_once(&self, command: api::robot_command::Command) -> Result<u32, String> {
        let mut c = self.c.command.clone();
        let link = self.link.clone();
        // Bound before the call: a guard in the request's expression would be
        // held until the call returns, and the time sync task waits for it.
        let clock_identifier = lock(&link.clock_id).clone();
        let request = api::RobotCommandRequest {
            header: link.header(),
            lease: link.next_lease(),
            command: Some(api::RobotCommand {
                command: Some(command),
            }),
            clock_identifier,
        };
        let r = self
            .rt
            .block_on(rpc("RobotCommand", c.robot_command(request)))?;
        check_lease(r.lease_use_result.as_ref())?;
        if r.status != api::robot_command_response::Status::Ok as i32 {
            let name = api::robot_command_response::Status::try_from(r.status)
                .map(|s| s.as_str_name())
                .unwrap_or("unknown status");
            return Err(format!(
                "the robot refused the command ({name}: {})",
                r.message
            ));
        }
        Ok(r.robot_command_id)
    }

    fn feedback(&self, id: u32) -> Result<api::synchronized_command::Feedback, String> {
        self.guarded(|| self.feedback_once(id))
    }

    fn feedback_once(&self, id: u32) -> Result<api::synchronized_command::Feedback, String> {
        let mut c = self.c.command.clone();
        let r = self.rt.block_on(rpc(
            "RobotCommandFeedback",
            c.robot_command_feedback(api::RobotCommandFeedbackRequest {
                header: self.link.header(),
                robot_command_id: id,
            }),
        ))?;
        match r.feedback.and_then(|f| f.command) {
            Some(api::robot_command_feedback::Command::SynchronizedFeedback(s)) => Ok(s),
            _ => Err("the robot sent no synchronized feedback".into()),
        }
    }

    /// Polls `done` on a command's feedback until it says yes, no, or time runs out.
    fn until(
        &self,
        id: u32,
        seconds: f64,
        done: impl Fn(&api::synchronized_command::Feedback) -> Option<bool>,
    ) -> Result<bool, String> {
        let deadline = std::time::Instant::now() + Duration::from_secs_f64(seconds);
        loop {
            let f = self.feedback(id)?;
            if let Some(r) = done(&f) {
                return Ok(r);
            }
            if std::time::Instant::now() > deadline {
                return Err(format!("no result within {seconds} s"));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn stand(&mut self) -> Result<(), StartError> {
        let e = start_err(Step::Stand);
        let id = self
            .command(mobility(
                api::mobility_command::request::Command::StandRequest(Default::default()),
            ))
            .map_err(&e)?;
        let standing = self
            .until(id, 20.0, |f| {
                let m = f.mobility_command_feedback.as_ref()?;
                if m.status != api::robot_command_feedback_status::Status::Processing as i32 {
                    return Some(false);
                }
                match m.feedback.as_ref()? {
                    api::mobility_command::feedback::Feedback::StandFeedback(s) => (s.status
                        == api::stand_command::feedback::Status::IsStanding as i32)
                        .then_some(true),
                    _ => Some(false),
                }
            })
            .map_err(&e)?;
        if !standing {
            return Err(e("the stand command ended without standing".into()));
        }
        Ok(())
    }

    fn unstow(&mut self) -> Result<(), StartError> {
        let e = start_err(Step::ArmUnstow);
        let id = self
            .command(arm(
                api::arm_command::request::Command::NamedArmPositionCommand(
                    api::named_arm_positions_command::Request {
                        position: api::named_arm_positions_command::Positions::Ready as i32,
                    },
                ),
            ))
            .map_err(&e)?;
        self.arm_command = Some(id);
        let ready = self.until(id, 20.0, named_arm_done).map_err(&e)?;
        if !ready {
            return Err(e("the arm did not reach its ready position".into()));
        }
        Ok(())
    }

    fn state_proto(&self) -> Result<api::RobotState, String> {
        self.guarded(|| self.state_once())
    }

    fn state_once(&self) -> Result<api::RobotState, String> {
        let mut c = self.c.state.clone();
        self.rt
            .block_on(rpc(
                "GetRobotState",
                c.get_robot_state(api::RobotStateRequest {
                    header: self.link.header(),
                }),
            ))
            .map(|r| r.robot_state.unwrap_or_default())
    }

    /// `T_flat_body_base`: down by the body height (from `gpe` when sent).
    fn t_flat_body_base(snapshot: &api::FrameTreeSnapshot) -> Pose {
        let h = convert::a_tform_b(snapshot, "gpe", "body")
            .map(|t| t.translation.z)
            .filter(|h| h.is_finite() && *h > 0.1 && *h < 1.5)
            .unwrap_or(spot::NOMINAL_BODY_HEIGHT);
        Pose::translation(0.0, 0.0, -h)
    }

    /// `T_base_hand` from a frame tree snapshot.
    fn t_base_hand(snapshot: &api::FrameTreeSnapshot) -> Option<Pose> {
        convert::a_tform_b(snapshot, "flat_body", "hand")
            .map(|t_flat_body_hand| Self::t_flat_body_base(snapshot).inverse() * t_flat_body_hand)
    }

    fn driver_error(&self, e: String) -> RobotError {
        self.link.set_fault(e.clone());
        RobotError::Driver(e)
    }

    /// Stops the robot, sits it down if asked, returns the lease and ends
    /// the keep-alives (the E-Stop endpoint stops checking in: a robot left
    /// standing settles and cuts power after the endpoint's timeout).
    pub fn close(&mut self, sit: bool) -> Result<(), String> {
        if self.closed {
            return Ok(());
        }
        self.closed = true;
        self.stop();
        let mut result = Ok(());
        if sit {
            let done = self
                .command(full_body(
                    api::full_body_command::request::Command::SafePowerOffRequest(
                        Default::default(),
                    ),
                ))
                .and_then(|_| {
                    let deadline = std::time::Instant::now() + Duration::from_secs(20);
                    loop {
                        let s = self.state_proto()?;
                        if s.power_state.map(|p| p.motor_power_state)
                            == Some(spot::motor_power::OFF)
                        {
                            return Ok(());
                        }
                        if std::time::Instant::now() > deadline {
                            return Err("the robot did not power off within 20 s".to_string());
                        }
                        std::thread::sleep(Duration::from_millis(50));
                    }
                });
            if let Err(e) = done {
                result = Err(e);
            }
        }
        if let Some(lease) = self.link.current_lease() {
            let mut c = self.c.lease.clone();
            let r = self.rt.block_on(rpc(
                "ReturnLease",
                c.return_lease(api::ReturnLeaseRequest {
                    header: self.link.header(),
                    lease: Some(lease),
                }),
            ));
            if let Err(e) = r {
                result = result.and(Err(e));
            }
            *lock(&self.link.lease) = None;
        }
        self.link.stop.store(true, Ordering::SeqCst);
        result
    }

    /// The robot's ID.
    pub fn robot_id(&self) -> &str {
        &self.robot_id
    }

    /// The fault the driver has seen, if any (a lost link, lease or E-Stop).
    pub fn fault(&self) -> Option<String> {
        lock(&self.link.fault).clone()
    }

    /// Robot minus local clock now, seconds.
    pub fn clock_skew(&self) -> f64 {
        lock(&self.link.clock)
            .skew_at(client::unix_now())
            .unwrap_or(0.0)
    }

    fn capture_once(&mut self, camera: CameraId, what: Capture) -> Result<Frame, RobotError> {
        let (name, depth, decimate) = match what {
            Capture::Grey | Capture::GreyForMarkers => (camera.spot_image_source(), false, 1),
            Capture::Depth => (camera.spot_depth_source(), true, 1),
            Capture::DepthDecimated(n) => (camera.spot_depth_source(), true, n.max(1)),
        };
        let request = api::ImageRequest {
            image_source_name: name.into(),
            quality_percent: 100.0,
            image_format: api::image::Format::Raw as i32,
            resize_ratio: if decimate > 1 {
                1.0 / decimate as f64
            } else {
                0.0
            },
            pixel_format: if depth {
                api::image::PixelFormat::DepthU16
            } else {
                api::image::PixelFormat::GreyscaleU8
            } as i32,
            ..Default::default()
        };
        let mut c = self.c.image.clone();
        let r = self
            .rt
            .block_on(rpc(
                "GetImage",
                c.get_image(api::GetImageRequest {
                    header: self.link.header(),
                    image_requests: vec![request.clone()],
                }),
            ))
            .map_err(RobotError::Camera)?;
        let mut resp = r
            .image_responses
            .into_iter()
            .next()
            .ok_or_else(|| RobotError::Camera(format!("{name}: no image")))?;
        let mut local_decimate = 1;
        if resp.status == api::image_response::Status::UnsupportedResizeRatioRequested as i32 {
            // A robot that cannot decimate: take the full frame and decimate here.
            let full = api::ImageRequest {
                resize_ratio: 0.0,
                ..request
            };
            resp = self
                .rt
                .block_on(rpc(
                    "GetImage",
                    c.get_image(api::GetImageRequest {
                        header: self.link.header(),
                        image_requests: vec![full],
                    }),
                ))
                .map_err(RobotError::Camera)?
                .image_responses
                .into_iter()
                .next()
                .ok_or_else(|| RobotError::Camera(format!("{name}: no image")))?;
            local_decimate = decimate;
        }
        if resp.status != api::image_response::Status::Ok as i32 {
            let why = api::image_response::Status::try_from(resp.status)
                .map(|s| s.as_str_name())
                .unwrap_or("unknown");
            return Err(RobotError::Camera(format!("{name}: {why}")));
        }
        let source = resp.source.unwrap_or_default();
        let shot = resp.shot.unwrap_or_default();
        let img = shot.image.unwrap_or_default();
        let k = match source.camera_models.as_ref() {
            Some(api::image_source::CameraModels::Pinhole(p)) => p.intrinsics.as_ref(),
            _ => None,
        }
        .ok_or_else(|| RobotError::Camera(format!("{name}: no pinhole intrinsics")))?;
        let (f, pp) = (
            k.focal_length.unwrap_or_default(),
            k.principal_point.unwrap_or_default(),
        );
        let (cols, rows) = (img.cols.max(0) as usize, img.rows.max(0) as usize);
        let intrinsics = PinholeIntrinsics {
            fx: f.x,
            fy: f.y,
            cx: pp.x,
            cy: pp.y,
            width: cols as u32,
            height: rows as u32,
        };
        let snapshot = shot.transforms_snapshot.unwrap_or_default();
        let t_flat_body_sensor =
            convert::a_tform_b(&snapshot, "flat_body", &shot.frame_name_image_sensor).ok_or_else(
                || {
                    RobotError::Camera(format!(
                        "{name}: its frame '{}' is not in the snapshot",
                        shot.frame_name_image_sensor
                    ))
                },
            )?;
        let t_base_camera = Self::t_flat_body_base(&snapshot).inverse() * t_flat_body_sensor;
        let robot_t = shot
            .acquisition_time
            .as_ref()
            .and_then(convert::seconds)
            .unwrap_or_else(|| self.link.robot_now());
        let stamp = robot_t - self.start;
        if img.format != api::image::Format::Raw as i32 {
            return Err(RobotError::Camera(format!(
                "{name}: not a RAW image (format {})",
                img.format
            )));
        }
        if depth {
            if img.pixel_format != api::image::PixelFormat::DepthU16 as i32
                || img.data.len() != cols * rows * 2
            {
                return Err(RobotError::Camera(format!(
                    "{name}: not a {cols}x{rows} DEPTH_U16 image"
                )));
            }
            let scale = if source.depth_scale > 0.0 {
                source.depth_scale
            } else {
                1000.0
            };
            let (cloud, intrinsics) =
                depth_cloud(&img.data, intrinsics, scale, local_decimate.max(1) as usize);
            Ok(Frame::Depth(DepthFrame {
                cloud,
                intrinsics,
                t_base_camera,
                stamp,
            }))
        } else {
            if img.pixel_format != api::image::PixelFormat::GreyscaleU8 as i32
                || img.data.len() != cols * rows
            {
                return Err(RobotError::Camera(format!(
                    "{name}: not a {cols}x{rows} GREYSCALE_U8 image"
                )));
            }
            let image = GrayImage::from_raw(cols as u32, rows as u32, img.data)
                .ok_or_else(|| RobotError::Camera(format!("{name}: bad image size")))?;
            Ok(Frame::Grey(GreyFrame {
                image,
                intrinsics,
                t_base_camera,
                stamp,
            }))
        }
    }
}

/// One E-Stop check-in at level NONE, answering `challenge`.
async fn estop_check_in(
    c: &mut Clients,
    link: &Link,
    endpoint: &api::EstopEndpoint,
    challenge: u64,
) -> Result<api::EstopCheckInResponse, String> {
    let req = api::EstopCheckInRequest {
        header: link.header(),
        endpoint: Some(endpoint.clone()),
        challenge,
        response: !challenge,
        stop_level: api::EstopStopLevel::EstopLevelNone as i32,
    };
    rpc("EstopCheckIn", c.estop.estop_check_in(req)).await
}

fn check_lease(r: Option<&api::LeaseUseResult>) -> Result<(), String> {
    match r {
        Some(u) if u.status != api::lease_use_result::Status::Ok as i32 => {
            let name = api::lease_use_result::Status::try_from(u.status)
                .map(|s| s.as_str_name())
                .unwrap_or("unknown");
            Err(format!("the robot refused our lease ({name})"))
        }
        _ => Ok(()),
    }
}

/// A RAW `DEPTH_U16` image (`data`, little-endian, `full`'s size; 0 and
/// 65535 mean no depth) as an organized cloud in the optical frame, taking
/// every `step`-th pixel per axis (a robot that cannot decimate); with the
/// intrinsics of exactly the pixels taken: a sampled pixel `u` is the full
/// image's `u·step`, so the principal point scales as `c/step` (not as the
/// centre of a `step`-wide block, which would aim every point 1.5 full
/// pixels off at a step of 4).
fn depth_cloud(
    data: &[u8],
    full: PinholeIntrinsics,
    scale: f64,
    step: usize,
) -> (PointCloud, PinholeIntrinsics) {
    let (cols, rows) = (full.width as usize, full.height as usize);
    let (w, h) = (cols / step, rows / step);
    let s = step as f64;
    let k = PinholeIntrinsics {
        fx: full.fx / s,
        fy: full.fy / s,
        cx: full.cx / s,
        cy: full.cy / s,
        width: w as u32,
        height: h as u32,
    };
    let mut points = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let i = (v * step * cols + u * step) * 2;
            let raw = u16::from_le_bytes([data[i], data[i + 1]]);
            if raw == 0 || raw == u16::MAX {
                points.push([f32::NAN; 3]);
                continue;
            }
            let z = raw as f64 / scale;
            let x = (u as f64 - k.cx) / k.fx * z;
            let y = (v as f64 - k.cy) / k.fy * z;
            points.push([x as f32, y as f32, z as f32]);
        }
    }
    let cloud = PointCloud {
        points,
        width: w,
        height: h,
    };
    (cloud, k)
}

fn mobility(m: api::mobility_command::request::Command) -> api::robot_command::Command {
    api::robot_command::Command::SynchronizedCommand(api::synchronized_command::Request {
        mobility_command: Some(api::mobility_command::Request {
            command: Some(m),
            params: None,
        }),
        ..Default::default()
    })
}

fn arm(a: api::arm_command::request::Command) -> api::robot_command::Command {
    api::robot_command::Command::SynchronizedCommand(api::synchronized_command::Request {
        arm_command: Some(api::arm_command::Request {
            command: Some(a),
            params: None,
        }),
        ..Default::default()
    })
}

fn full_body(f: api::full_body_command::request::Command) -> api::robot_command::Command {
    api::robot_command::Command::FullBodyCommand(api::full_body_command::Request {
        command: Some(f),
        params: None,
    })
}

fn claw(angle: f64, torque: Option<f64>) -> api::robot_command::Command {
    api::robot_command::Command::SynchronizedCommand(api::synchronized_command::Request {
        gripper_command: Some(api::gripper_command::Request {
            command: Some(api::gripper_command::request::Command::ClawGripperCommand(
                api::claw_gripper_command::Request {
                    trajectory: Some(api::ScalarTrajectory {
                        points: vec![api::ScalarTrajectoryPoint {
                            point: angle,
                            velocity: None,
                            time_since_reference: None,
                        }],
                        ..Default::default()
                    }),
                    maximum_torque: torque,
                    ..Default::default()
                },
            )),
        }),
        ..Default::default()
    })
}

/// `Some(true)` when a named arm position is reached, `Some(false)` when it cannot be.
fn named_arm_done(f: &api::synchronized_command::Feedback) -> Option<bool> {
    use api::arm_command::feedback::Feedback as A;
    use api::named_arm_positions_command::feedback::Status;
    let a = f.arm_command_feedback.as_ref()?;
    if a.status != api::robot_command_feedback_status::Status::Processing as i32 {
        return Some(false);
    }
    match a.feedback.as_ref()? {
        A::NamedArmPositionFeedback(n) if n.status == Status::Complete as i32 => Some(true),
        A::NamedArmPositionFeedback(n) if n.status == Status::StalledHoldingItem as i32 => {
            Some(false)
        }
        _ => None,
    }
}

fn claw_done(f: &api::synchronized_command::Feedback) -> Option<bool> {
    use api::claw_gripper_command::feedback::Status;
    let g = f.gripper_command_feedback.as_ref()?;
    if g.status != api::robot_command_feedback_status::Status::Processing as i32 {
        return Some(false);
    }
    match g.command.as_ref()? {
        api::gripper_command::feedback::Command::ClawGripperFeedback(c) => {
            (c.status == Status::AtGoal as i32 || c.status == Status::ApplyingForce as i32)
                .then_some(true)
        }
    }
}

/// kitpick's gripper reading from Spot's manipulator state.
#[allow(deprecated)] // estimated_end_effector_force_in_hand: what a Spot reports
fn gripper_state(s: &api::RobotState) -> GripperState {
    let m = s.manipulator_state.unwrap_or_default();
    let f = m.estimated_end_effector_force_in_hand.unwrap_or_default();
    GripperState {
        holding: m.is_gripper_holding_item,
        force: (f.x * f.x + f.y * f.y + f.z * f.z).sqrt(),
        opening: m.gripper_open_percentage / 100.0 * spot::CLAW_MAX_OPENING,
    }
}

fn planar(p: &Pose) -> [f64; 3] {
    kitpick_geometry::Pose2::from_pose(p).to_array()
}

impl Robot for SpotRobot {
    fn id(&self) -> String {
        self.robot_id.clone()
    }

    fn now(&self) -> f64 {
        self.link.robot_now() - self.start
    }

    fn wait(&mut self, dt: f64) {
        let end = self.now() + dt.max(0.0);
        loop {
            let left = end - self.now();
            // Nothing to wait for on a link that is gone: the mission's health check follows.
            if left <= 0.0 || self.fault().is_some() {
                break;
            }
            // Sleep in wall seconds: the robot clock may run faster (a served simulator's time scale).
            let rate = lock(&self.link.clock).rate();
            std::thread::sleep(Duration::from_secs_f64((left / rate).clamp(0.0005, 0.05)));
        }
    }

    fn command_base_velocity(&mut self, vx: f64, vy: f64, wz: f64) {
        let end = self.link.robot_now() + VELOCITY_HOLD;
        let r = self.command(mobility(
            api::mobility_command::request::Command::Se2VelocityRequest(
                api::se2_velocity_command::Request {
                    end_time: Some(convert::timestamp(end)),
                    se2_frame_name: "body".into(),
                    velocity: Some(api::Se2Velocity {
                        linear: Some(api::Vec2 { x: vx, y: vy }),
                        angular: wz,
                    }),
                    slew_rate_limit: None,
                },
            ),
        ));
        if let Err(e) = r {
            self.link.set_fault(format!("base velocity: {e}"));
        }
    }

    fn odometry(&self) -> [f64; 3] {
        match self.state_proto() {
            Ok(s) => s
                .kinematic_state
                .and_then(|k| k.transforms_snapshot)
                .and_then(|snap| convert::a_tform_b(&snap, "odom", "body"))
                .map(|t| planar(&t))
                .unwrap_or([f64::NAN; 3]),
            Err(e) => {
                self.link.set_fault(format!("odometry: {e}"));
                [f64::NAN; 3]
            }
        }
    }

    fn command_hand(
        &mut self,
        t_base_hand: Pose,
        max_tracking_error: f64,
    ) -> Result<(), RobotError> {
        let snapshot = self
            .state_proto()
            .map_err(|e| self.driver_error(e))?
            .kinematic_state
            .and_then(|k| k.transforms_snapshot)
            .unwrap_or_default();
        let t_flat_body_hand = Self::t_flat_body_base(&snapshot) * t_base_hand;
        // From the same state read: where the hand is now.
        let distance = Self::t_base_hand(&snapshot)
            .map(|t| (t.translation.vector - t_base_hand.translation.vector).norm())
            .unwrap_or(0.0);
        let cmd = arm(api::arm_command::request::Command::ArmCartesianCommand(
            api::arm_cartesian_command::Request {
                root_frame_name: "flat_body".into(),
                pose_trajectory_in_task: Some(api::Se3Trajectory {
                    points: vec![api::Se3TrajectoryPoint {
                        pose: Some(convert::se3(&t_flat_body_hand)),
                        velocity: None,
                        time_since_reference: Some(convert::duration(
                            (distance / HAND_SPEED).max(0.1),
                        )),
                    }],
                    ..Default::default()
                }),
                max_pos_tracking_error: Some(max_tracking_error),
                ..Default::default()
            },
        ));
        let id = self.command(cmd).map_err(RobotError::Driver)?;
        self.arm_command = Some(id);
        // A target the arm cannot reach stalls at once.
        let f = self.feedback(id).map_err(RobotError::Driver)?;
        if let Some(api::arm_command::feedback::Feedback::ArmCartesianFeedback(a)) = f
            .arm_command_feedback
            .as_ref()
            .and_then(|a| a.feedback.as_ref())
        {
            if a.status == api::arm_cartesian_command::feedback::Status::TrajectoryStalled as i32 {
                return Err(RobotError::OutOfReach(format!(
                    "the arm stalls {:.0} mm from the target",
                    a.measured_pos_distance_to_goal * 1e3
                )));
            }
        }
        Ok(())
    }

    fn hand_pose(&self) -> Pose {
        let snapshot = self
            .state_proto()
            .ok()
            .and_then(|s| s.kinematic_state)
            .and_then(|k| k.transforms_snapshot);
        match snapshot.as_ref().and_then(Self::t_base_hand) {
            Some(t) => t,
            None => {
                self.link
                    .set_fault("hand pose: the robot sent no hand frame".into());
                Pose::identity()
            }
        }
    }

    fn arm_moving(&self) -> bool {
        use api::arm_command::feedback::Feedback as A;
        let Some(id) = self.arm_command else {
            return false;
        };
        match self.feedback(id) {
            Ok(f) => match f.arm_command_feedback.and_then(|a| a.feedback) {
                Some(A::ArmCartesianFeedback(a)) => {
                    a.status == api::arm_cartesian_command::feedback::Status::InProgress as i32
                }
                Some(A::NamedArmPositionFeedback(n)) => {
                    n.status
                        == api::named_arm_positions_command::feedback::Status::InProgress as i32
                }
                _ => false,
            },
            Err(e) => {
                self.link.set_fault(format!("arm feedback: {e}"));
                false
            }
        }
    }

    fn close_gripper(&mut self, force: f64) -> GripperState {
        let torque = (force.max(0.0) * spot::CLAW_LEVER).max(0.01);
        match self.command(claw(0.0, Some(torque))) {
            Ok(id) => {
                if let Err(e) = self.until(id, 5.0, claw_done) {
                    self.link.set_fault(format!("gripper: {e}"));
                }
            }
            Err(e) => self.link.set_fault(format!("gripper: {e}")),
        }
        self.gripper()
    }

    fn open_gripper(&mut self) {
        match self.command(claw(spot::CLAW_OPEN_ANGLE, None)) {
            Ok(id) => {
                if let Err(e) = self.until(id, 5.0, claw_done) {
                    self.link.set_fault(format!("gripper: {e}"));
                }
            }
            Err(e) => self.link.set_fault(format!("gripper: {e}")),
        }
    }

    fn gripper(&self) -> GripperState {
        match self.state_proto() {
            Ok(s) => gripper_state(&s),
            Err(e) => {
                self.link.set_fault(format!("gripper state: {e}"));
                GripperState {
                    holding: false,
                    force: 0.0,
                    opening: 0.0,
                }
            }
        }
    }

    fn health(&self) -> Result<(), RobotError> {
        if let Some(f) = self.fault() {
            return Err(RobotError::Driver(f));
        }
        // Cheap enough every tick (a state read), and it catches an E-Stop
        // another client pressed: the motors go off.
        let s = self
            .state_proto()
            .map_err(|e| self.driver_error(format!("robot state: {e}")))?;
        let power = s.power_state.unwrap_or_default();
        if power.motor_power_state != spot::motor_power::ON {
            let why = if power.motor_power_error_message.is_empty() {
                "the motors are off".to_string()
            } else {
                format!("the motors are off: {}", power.motor_power_error_message)
            };
            return Err(self.driver_error(why));
        }
        Ok(())
    }

    fn capture(&mut self, camera: CameraId, what: Capture) -> Result<Frame, RobotError> {
        if let Some(f) = self.fault() {
            return Err(RobotError::Driver(f));
        }
        self.capture_once(camera, what)
    }

    fn stop(&mut self) {
        let cmd =
            api::robot_command::Command::SynchronizedCommand(api::synchronized_command::Request {
                mobility_command: Some(api::mobility_command::Request {
                    command: Some(api::mobility_command::request::Command::StopRequest(
                        Default::default(),
                    )),
                    params: None,
                }),
                arm_command: Some(api::arm_command::Request {
                    command: Some(api::arm_command::request::Command::ArmStopCommand(
                        Default::default(),
                    )),
                    params: None,
                }),
                gripper_command: None,
            });
        if let Err(e) = self.command(cmd) {
            self.link.set_fault(format!("stop: {e}"));
        }
    }

    fn state(&self) -> RobotState {
        let s = match self.state_proto() {
            Ok(s) => s,
            Err(e) => {
                self.link.set_fault(format!("robot state: {e}"));
                return RobotState {
                    time: self.now(),
                    t_odom_base: [f64::NAN; 3],
                    velocity: [0.0; 3],
                    arm_moving: false,
                    gripper: GripperState {
                        holding: false,
                        force: 0.0,
                        opening: 0.0,
                    },
                    fault: self.fault(),
                };
            }
        };
        let k = s.kinematic_state.clone().unwrap_or_default();
        let snap = k.transforms_snapshot.unwrap_or_default();
        let t_odom_body = convert::a_tform_b(&snap, "odom", "body").unwrap_or_else(Pose::identity);
        let v = k.velocity_of_body_in_odom.unwrap_or_default();
        let lin = v.linear.unwrap_or_default();
        let yaw = planar(&t_odom_body)[2];
        let (sn, cs) = yaw.sin_cos();
        // A lost link, lease or E-Stop is `health`'s; here what the robot itself reports.
        let mut fault = s
            .system_fault_state
            .as_ref()
            .and_then(|f| f.faults.first())
            .map(|f| format!("{}: {}", f.name, f.error_message));
        if fault.is_none() {
            if let Some(f) = s
                .behavior_fault_state
                .as_ref()
                .and_then(|f| f.faults.first())
            {
                fault = Some(format!(
                    "behaviour fault {} (cause {})",
                    f.behavior_fault_id, f.cause
                ));
            }
        }
        RobotState {
            time: k
                .acquisition_timestamp
                .as_ref()
                .and_then(convert::seconds)
                .map(|t| t - self.start)
                .unwrap_or_else(|| self.now()),
            t_odom_base: planar(&t_odom_body),
            velocity: [
                cs * lin.x + sn * lin.y,
                -sn * lin.x + cs * lin.y,
                v.angular.unwrap_or_default().z,
            ],
            arm_moving: self.arm_moving(),
            gripper: gripper_state(&s),
            fault,
        }
    }
}

impl Drop for SpotRobot {
    fn drop(&mut self) {
        let _ = self.close(false);
        // SAFETY: the runtime is taken once, here, and not used afterwards.
        let rt = unsafe { std::mem::ManuallyDrop::take(&mut self.rt) };
        rt.shutdown_timeout(Duration::from_millis(500));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kitpick_geometry::Vec3;

    #[test]
    fn a_depth_image_taken_every_fourth_pixel_keeps_each_pixels_ray() {
        let full = PinholeIntrinsics {
            fx: 220.0,
            fy: 221.0,
            cx: 211.3,
            cy: 119.6,
            width: 424,
            height: 240,
        };
        // Depth rising along the rows and columns, with one pixel without depth.
        let raw = |u: usize, v: usize| (1000 + u + 3 * v) as u16;
        let mut data = Vec::new();
        for v in 0..240 {
            for u in 0..424 {
                let r = if (u, v) == (8, 4) { 0 } else { raw(u, v) };
                data.extend_from_slice(&r.to_le_bytes());
            }
        }
        for step in [1, 4] {
            let (cloud, k) = depth_cloud(&data, full, 1000.0, step);
            assert_eq!((cloud.width, cloud.height), (424 / step, 240 / step));
            assert_eq!((k.width, k.height), (424 / step as u32, 240 / step as u32));
            for (v, u) in [(0, 0), (3, 17), (59, 105)] {
                let (fu, fv) = (u * step, v * step);
                if fu >= 424 || fv >= 240 {
                    continue;
                }
                let p = cloud.points[v * cloud.width + u];
                let z = raw(fu, fv) as f64 / 1000.0;
                // The full image's pixel (u·step, v·step), unprojected.
                let x = (fu as f64 - full.cx) / full.fx * z;
                let y = (fv as f64 - full.cy) / full.fy * z;
                for (got, want) in [(p[0], x), (p[1], y), (p[2], z)] {
                    assert!(
                        (got as f64 - want).abs() < 1e-6,
                        "step {step} ({u}, {v}): {p:?}"
                    );
                }
                // And the intrinsics project it back onto its pixel.
                let (pu, pv) = k.project(&Vec3::new(x, y, z)).unwrap();
                assert!((pu - u as f64).abs() < 1e-9 && (pv - v as f64).abs() < 1e-9);
            }
            let hole = cloud.points[(4 / step) * cloud.width + 8 / step];
            assert!(hole[2].is_nan(), "step {step}");
        }
    }
}
