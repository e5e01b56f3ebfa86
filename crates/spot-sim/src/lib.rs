//! kitpick's warehouse simulator served as a Boston Dynamics Spot over
//! Spot's own gRPC API (TLS, token auth), so that the official Spot SDK, a
//! spot_ros2 driver or kitpick's own Spot driver can drive it as they would
//! drive a robot.
//!
//! Served: `AuthService`, `DirectoryService`, `TimeSyncService`,
//! `RobotIdService`, `EstopService`, `LeaseService`, `PowerService`
//! (motors on/off), `RobotStateService` (`GetRobotState`),
//! `RobotCommandService` (stand, sit, stop, `se2_velocity_request`, named arm
//! positions, `arm_cartesian_command`, arm stop, `claw_gripper_command`, safe
//! power off), `ImageService` (every body and hand camera, greyscale JPEG or
//! RAW, depth U16). Every other RPC of these services answers
//! `UNIMPLEMENTED`; other services are not served.
//!
//! Clocks: the robot clock is the UNIX time at start (plus an optional skew)
//! plus the simulated time, which runs `time_scale` times faster than the
//! wall clock. Timeouts that guard the link to the operator (E-Stop
//! check-ins, lease staleness, token lifetime) run on the wall clock.

pub mod estop;
pub mod lease;
pub mod model;
pub mod services;
pub mod tls;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use kitpick_sim::{Scenario, SimDriver, World};
use kitpick_spot_api::api;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Identity, Server, ServerTlsConfig};

pub use kitpick_spot_api::convert;
pub use model::SpotModel;
pub use services::{Credentials, ServedClock, Shared, Spot};
pub use tls::{TlsError, TlsIdentity};

/// Spot's message size limit, bytes (the SDK's channels use the same).
pub const MAX_MESSAGE_SIZE: usize = 100 * 1024 * 1024;
/// Wall-clock period of the simulation stepper.
pub const STEP_PERIOD: Duration = Duration::from_millis(5);

/// How to serve.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Address to bind (port 0 picks a free port).
    pub addr: SocketAddr,
    /// The world.
    pub scenario: Scenario,
    /// Seed of the world and the robot's noise.
    pub seed: u64,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    /// Robot clock minus the host's clock, seconds (0 for a robot whose
    /// clock is in sync; tests use a skew to catch unconverted timestamps).
    pub clock_skew: f64,
    /// Login.
    pub credentials: Credentials,
    /// Where to write `ca.pem` (and the server's certificate and key).
    pub tls_dir: PathBuf,
    /// A lease unused for this long (wall clock) may be acquired by another client.
    pub lease_stale_after: Duration,
    /// Tests only: append the simulator's ground truth at every full hand
    /// depth capture to this file (JSON lines), for measuring a remote
    /// client's localization; a real robot has no such thing.
    pub truth_log: Option<PathBuf>,
}

/// Why serving failed.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The certificates.
    #[error(transparent)]
    Tls(#[from] TlsError),
    /// Binding the address.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The cause.
        source: std::io::Error,
    },
    /// A bad option.
    #[error("{0}")]
    Config(String),
    /// The gRPC transport.
    #[error("gRPC server: {0}")]
    Transport(#[from] tonic::transport::Error),
}

/// A running served robot.
pub struct Running {
    /// The bound address.
    pub addr: SocketAddr,
    /// The CA certificate file clients load.
    pub ca_path: PathBuf,
    /// The CA certificate, PEM.
    pub ca_pem: String,
    /// The robot's ID (scenario robot ID).
    pub robot_id: String,
    /// Shared state (tests read the simulator's ground truth through it).
    pub shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    server: tokio::task::JoinHandle<Result<(), tonic::transport::Error>>,
    stepper: Option<std::thread::JoinHandle<()>>,
}

impl Running {
    /// Stops serving and waits for the server and the stepper to end.
    pub async fn shutdown(mut self) -> Result<(), ServeError> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        let served = (&mut self.server).await;
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.stepper.take() {
            let _ = h.join();
        }
        match served {
            Ok(r) => r.map_err(ServeError::from),
            Err(e) => Err(ServeError::Config(format!("server task: {e}"))),
        }
    }

    /// Waits until the server ends by itself (it does not, unless it fails).
    pub async fn wait(&mut self) -> Result<(), ServeError> {
        match (&mut self.server).await {
            Ok(r) => r.map_err(ServeError::from),
            Err(e) => Err(ServeError::Config(format!("server task: {e}"))),
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
    }
}

/// Builds the world, writes the certificates, binds and starts serving
/// (inside a tokio runtime); returns once the server accepts connections.
pub async fn start(config: ServeConfig) -> Result<Running, ServeError> {
    if !(config.time_scale.is_finite() && config.time_scale > 0.0 && config.time_scale <= 1000.0) {
        return Err(ServeError::Config(format!(
            "--time-scale must be in (0, 1000], not {}",
            config.time_scale
        )));
    }
    if !config.clock_skew.is_finite() {
        return Err(ServeError::Config("the clock skew must be finite".into()));
    }
    let identity = TlsIdentity::generate()?;
    let ca_path = identity.write_to(&config.tls_dir)?;

    let world = World::new(&config.scenario, config.seed);
    let driver = SimDriver::new(world, config.seed);
    let host_now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0);
    let epoch = host_now + config.clock_skew;
    let model = SpotModel::new(driver, epoch, config.seed, config.lease_stale_after);
    let clock = ServedClock::new(epoch, config.time_scale);
    let mut shared = Shared::new(model, clock, config.credentials.clone());
    if let Some(p) = &config.truth_log {
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(p)
            .map_err(|e| ServeError::Config(format!("{}: {e}", p.display())))?;
        shared.truth_log = Some(std::sync::Mutex::new(f));
    }
    let shared = Arc::new(shared);
    let robot_id = shared.robot_id.clone();

    let stop = Arc::new(AtomicBool::new(false));
    let stepper = {
        let shared = shared.clone();
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("spot-sim-stepper".into())
            .spawn(move || {
                while !stop.load(Ordering::SeqCst) {
                    std::thread::sleep(STEP_PERIOD);
                    shared.step();
                }
            })
            .map_err(|e| ServeError::Config(format!("cannot start the simulation thread: {e}")))?
    };

    let listener = tokio::net::TcpListener::bind(config.addr)
        .await
        .map_err(|source| ServeError::Bind {
            addr: config.addr,
            source,
        })?;
    let addr = listener.local_addr().map_err(|source| ServeError::Bind {
        addr: config.addr,
        source,
    })?;
    let incoming = tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true));

    let spot = Spot {
        shared: shared.clone(),
    };
    let auth = {
        let shared = shared.clone();
        move |req: tonic::Request<()>| shared.check_token(req)
    };
    macro_rules! sized {
        ($server:ty) => {
            <$server>::new(spot.clone())
                .max_decoding_message_size(MAX_MESSAGE_SIZE)
                .max_encoding_message_size(MAX_MESSAGE_SIZE)
        };
    }
    use api::*;
    let router = Server::builder()
        .tls_config(
            ServerTlsConfig::new()
                .identity(Identity::from_pem(&identity.cert_pem, &identity.key_pem)),
        )?
        // Bootstrap services: reached before (auth) or without (robot-id) a token.
        .add_service(sized!(auth_service_server::AuthServiceServer<Spot>))
        .add_service(sized!(robot_id_service_server::RobotIdServiceServer<Spot>))
        .add_service(InterceptedService::new(
            sized!(directory_service_server::DirectoryServiceServer<Spot>),
            auth.clone(),
        ))
        .add_service(InterceptedService::new(
            sized!(time_sync_service_server::TimeSyncServiceServer<Spot>),
            auth.clone(),
        ))
        .add_service(InterceptedService::new(
            sized!(estop_service_server::EstopServiceServer<Spot>),
            auth.clone(),
        ))
        .add_service(InterceptedService::new(
            sized!(lease_service_server::LeaseServiceServer<Spot>),
            auth.clone(),
        ))
        .add_service(InterceptedService::new(
            sized!(power_service_server::PowerServiceServer<Spot>),
            auth.clone(),
        ))
        .add_service(InterceptedService::new(
            sized!(robot_state_service_server::RobotStateServiceServer<Spot>),
            auth.clone(),
        ))
        .add_service(InterceptedService::new(
            sized!(robot_command_service_server::RobotCommandServiceServer<Spot>),
            auth.clone(),
        ))
        .add_service(InterceptedService::new(
            sized!(image_service_server::ImageServiceServer<Spot>),
            auth,
        ));
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(router.serve_with_incoming_shutdown(incoming, async {
        let _ = rx.await;
    }));
    Ok(Running {
        addr,
        ca_path,
        ca_pem: identity.ca_pem,
        robot_id,
        shared,
        stop,
        shutdown: Some(tx),
        server,
        stepper: Some(stepper),
    })
}
