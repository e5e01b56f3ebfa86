//! Spot's gRPC services over the simulated robot. One [`Spot`] value serves
//! them all; each handler locks the model briefly (image rendering runs on a
//! blocking thread), answers with the response header Spot clients check
//! (`CODE_OK`, or the error a real robot gives) and never panics on input.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard, RwLock};
use std::time::{Duration, Instant};

use kitpick_robot::{Capture, Frame, Robot};
use kitpick_spot_api::api;
use tonic::{Request, Response, Status};

use crate::model::{self, SpotModel};
use kitpick_spot_api::convert::{self, timestamp};

/// Most image requests answered in one `GetImage` call.
pub const MAX_IMAGE_REQUESTS: usize = 32;

/// The served clock: the robot clock runs `scale` times faster than the
/// wall clock, from `epoch` (robot clock at simulated time 0).
#[derive(Debug, Clone)]
pub struct ServedClock {
    start: Instant,
    /// Robot clock at simulated time 0, UNIX seconds.
    pub epoch: f64,
    /// Simulated seconds per wall second.
    pub scale: f64,
}

impl ServedClock {
    /// A clock starting now at `epoch`.
    pub fn new(epoch: f64, scale: f64) -> Self {
        Self {
            start: Instant::now(),
            epoch,
            scale,
        }
    }

    /// Simulated seconds since start.
    pub fn sim_now(&self) -> f64 {
        self.start.elapsed().as_secs_f64() * self.scale
    }

    /// Robot clock now, UNIX seconds.
    pub fn robot_now(&self) -> f64 {
        self.epoch + self.sim_now()
    }
}

/// Who may log in and how long a token lives.
#[derive(Debug, Clone)]
pub struct Credentials {
    /// User name.
    pub user: String,
    /// Password.
    pub password: String,
    /// Token lifetime (a real Spot's last 12 hours), wall clock.
    pub token_lifetime: Duration,
}

/// The user a request's token belongs to (set by the token check).
#[derive(Debug, Clone)]
pub struct User(pub String);

/// Everything the services share.
pub struct Shared {
    /// The simulated robot.
    pub model: Mutex<SpotModel>,
    /// The latest robot state, published by the stepper (state polls never wait for a render).
    pub state: RwLock<Arc<api::RobotState>>,
    /// The served clock.
    pub clock: ServedClock,
    /// Login.
    pub credentials: Credentials,
    tokens: Mutex<HashMap<String, (String, Instant)>>,
    clocks: Mutex<HashMap<String, api::TimeSyncEstimate>>,
    /// The robot's nickname (scenario robot ID).
    pub robot_id: String,
    /// Tests only: where the ground truth of hand depth captures goes.
    pub truth_log: Option<Mutex<std::fs::File>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A handler never panics while holding a lock; if one ever did, the
    // state is still consistent enough to keep serving.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Shared {
    /// Shared state around a model.
    pub fn new(model: SpotModel, clock: ServedClock, credentials: Credentials) -> Self {
        let robot_id = model.driver.id();
        let state = model.robot_state(Instant::now());
        Self {
            model: Mutex::new(model),
            state: RwLock::new(Arc::new(state)),
            clock,
            credentials,
            tokens: Mutex::new(HashMap::new()),
            clocks: Mutex::new(HashMap::new()),
            robot_id,
            truth_log: None,
        }
    }

    /// Locks the model.
    pub fn model(&self) -> MutexGuard<'_, SpotModel> {
        lock(&self.model)
    }

    /// Advances the simulation to the served clock and publishes the state.
    pub fn step(&self) {
        let state = {
            let mut m = self.model();
            m.advance_to(self.clock.sim_now(), Instant::now());
            m.robot_state(Instant::now())
        };
        *self.state.write().unwrap_or_else(|e| e.into_inner()) = Arc::new(state);
    }

    fn issue_token(&self, user: &str) -> String {
        use rand::Rng;
        // A login secret, not part of the simulation: drawn from the OS-seeded
        // generator so that it cannot be guessed from the scenario seed.
        let token = format!("kitpick-sim.{:032x}", rand::thread_rng().gen::<u128>());
        let mut tokens = lock(&self.tokens);
        let now = Instant::now();
        tokens.retain(|_, (_, expiry)| *expiry > now);
        tokens.insert(
            token.clone(),
            (user.to_string(), now + self.credentials.token_lifetime),
        );
        token
    }

    /// The token check every service but auth and robot-id runs (as
    /// `authorization: Bearer <token>` metadata, like a real robot).
    pub fn check_token(&self, mut req: Request<()>) -> Result<Request<()>, Status> {
        let value = req
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .unwrap_or("");
        let token = value.strip_prefix("Bearer ").unwrap_or("");
        let user = {
            let tokens = lock(&self.tokens);
            match tokens.get(token) {
                Some((user, expiry)) if *expiry > Instant::now() => user.clone(),
                Some(_) => return Err(Status::unauthenticated("the user token has expired")),
                None => return Err(Status::unauthenticated("invalid user token")),
            }
        };
        req.extensions_mut().insert(User(user));
        Ok(req)
    }

    fn header(&self, req: Option<&api::RequestHeader>, received: f64) -> api::ResponseHeader {
        api::ResponseHeader {
            request_header: req.cloned(),
            request_received_timestamp: Some(timestamp(received)),
            response_timestamp: Some(timestamp(self.clock.robot_now())),
            error: Some(api::CommonError {
                code: api::common_error::Code::Ok as i32,
                ..Default::default()
            }),
            request: None,
        }
    }

    fn error_header(
        &self,
        req: Option<&api::RequestHeader>,
        received: f64,
        code: api::common_error::Code,
        message: impl Into<String>,
    ) -> api::ResponseHeader {
        let mut h = self.header(req, received);
        h.error = Some(api::CommonError {
            code: code as i32,
            message: message.into(),
            data: None,
        });
        h
    }

    /// The header of a request that has one, or an INVALID_REQUEST header.
    #[allow(clippy::result_large_err)] // both variants are the header a response carries
    fn checked_header(
        &self,
        req: Option<&api::RequestHeader>,
        received: f64,
    ) -> Result<api::ResponseHeader, api::ResponseHeader> {
        match req {
            Some(_) => Ok(self.header(req, received)),
            None => Err(self.error_header(
                None,
                received,
                api::common_error::Code::InvalidRequest,
                "the request has no header",
            )),
        }
    }
}

/// The simulated robot's gRPC services.
#[derive(Clone)]
pub struct Spot {
    /// Shared state.
    pub shared: Arc<Shared>,
}

impl Spot {
    fn now(&self) -> f64 {
        self.shared.clock.robot_now()
    }

    fn owner<T>(req: &Request<T>, header: Option<&api::RequestHeader>) -> api::LeaseOwner {
        api::LeaseOwner {
            client_name: header.map(|h| h.client_name.clone()).unwrap_or_default(),
            user_name: req
                .extensions()
                .get::<User>()
                .map(|u| u.0.clone())
                .unwrap_or_default(),
        }
    }
}

/// The directory: Spot's service names and types, with authorities modelled
/// on a real robot's (every one is covered by the `*.spot.robot` certificate).
pub const DIRECTORY: [(&str, &str, &str, bool); 10] = [
    ("auth", "bosdyn.api.AuthService", "auth.spot.robot", false),
    (
        "directory",
        "bosdyn.api.DirectoryService",
        "api.spot.robot",
        true,
    ),
    (
        "robot-id",
        "bosdyn.api.RobotIdService",
        "id.spot.robot",
        false,
    ),
    (
        "time-sync",
        "bosdyn.api.TimeSyncService",
        "api.spot.robot",
        true,
    ),
    ("estop", "bosdyn.api.EstopService", "estop.spot.robot", true),
    ("lease", "bosdyn.api.LeaseService", "api.spot.robot", true),
    ("power", "bosdyn.api.PowerService", "power.spot.robot", true),
    (
        "robot-state",
        "bosdyn.api.RobotStateService",
        "state.spot.robot",
        true,
    ),
    (
        "robot-command",
        "bosdyn.api.RobotCommandService",
        "command.spot.robot",
        true,
    ),
    ("image", "bosdyn.api.ImageService", "api.spot.robot", true),
];

fn entry(e: &(&str, &str, &str, bool), now: f64) -> api::ServiceEntry {
    api::ServiceEntry {
        name: e.0.into(),
        service_type: Some(api::service_entry::ServiceType::Type(e.1.into())),
        authority: e.2.into(),
        last_update: Some(timestamp(now)),
        user_token_required: e.3,
        ..Default::default()
    }
}

type Reply<T> = Result<Response<T>, Status>;

#[tonic::async_trait]
impl api::auth_service_server::AuthService for Spot {
    async fn get_auth_token(
        &self,
        req: Request<api::GetAuthTokenRequest>,
    ) -> Reply<api::GetAuthTokenResponse> {
        use api::get_auth_token_response::Status as S;
        let received = self.now();
        let r = req.into_inner();
        let s = &self.shared;
        let header = match s.checked_header(r.header.as_ref(), received) {
            Ok(h) => h,
            Err(h) => {
                return Ok(Response::new(api::GetAuthTokenResponse {
                    header: Some(h),
                    ..Default::default()
                }))
            }
        };
        let (status, token) = if !r.token.is_empty() {
            // Refresh: a valid token buys a new one.
            let user = lock(&s.tokens)
                .get(&r.token)
                .filter(|(_, expiry)| *expiry > Instant::now())
                .map(|(u, _)| u.clone());
            match user {
                Some(u) => (S::Ok, s.issue_token(&u)),
                None => (S::InvalidToken, String::new()),
            }
        } else if r.username == s.credentials.user && r.password == s.credentials.password {
            (S::Ok, s.issue_token(&r.username))
        } else {
            (S::InvalidLogin, String::new())
        };
        Ok(Response::new(api::GetAuthTokenResponse {
            header: Some(header),
            status: status as i32,
            token,
        }))
    }
}

#[tonic::async_trait]
impl api::directory_service_server::DirectoryService for Spot {
    async fn get_service_entry(
        &self,
        req: Request<api::GetServiceEntryRequest>,
    ) -> Reply<api::GetServiceEntryResponse> {
        use api::get_service_entry_response::Status as S;
        let received = self.now();
        let r = req.into_inner();
        let header = match self.shared.checked_header(r.header.as_ref(), received) {
            Ok(h) => h,
            Err(h) => {
                return Ok(Response::new(api::GetServiceEntryResponse {
                    header: Some(h),
                    ..Default::default()
                }))
            }
        };
        let found = DIRECTORY.iter().find(|e| e.0 == r.service_name);
        Ok(Response::new(api::GetServiceEntryResponse {
            header: Some(header),
            status: if found.is_some() {
                S::Ok
            } else {
                S::NonexistentService
            } as i32,
            service_entry: found.map(|e| entry(e, self.shared.clock.epoch)),
        }))
    }

    async fn list_service_entries(
        &self,
        req: Request<api::ListServiceEntriesRequest>,
    ) -> Reply<api::ListServiceEntriesResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = match self.shared.checked_header(r.header.as_ref(), received) {
            Ok(h) => h,
            Err(h) => {
                return Ok(Response::new(api::ListServiceEntriesResponse {
                    header: Some(h),
                    ..Default::default()
                }))
            }
        };
        Ok(Response::new(api::ListServiceEntriesResponse {
            header: Some(header),
            service_entries: DIRECTORY
                .iter()
                .map(|e| entry(e, self.shared.clock.epoch))
                .collect(),
        }))
    }
}

#[tonic::async_trait]
impl api::robot_id_service_server::RobotIdService for Spot {
    async fn get_robot_id(&self, req: Request<api::RobotIdRequest>) -> Reply<api::RobotIdResponse> {
        let received = self.now();
        let r = req.into_inner();
        let id = &self.shared.robot_id;
        Ok(Response::new(api::RobotIdResponse {
            header: Some(self.shared.header(r.header.as_ref(), received)),
            robot_id: Some(api::RobotId {
                serial_number: format!("kitpick-sim-{id}"),
                species: "spot".into(),
                version: "V3".into(),
                nickname: id.clone(),
                computer_serial_number: format!("kitpick-sim-{id}"),
                software_release: Some(api::RobotSoftwareRelease {
                    version: Some(api::SoftwareVersion {
                        major_version: 5,
                        minor_version: 2,
                        patch_level: 0,
                    }),
                    name: format!("kitpick simulator {}", env!("CARGO_PKG_VERSION")),
                    r#type: "simulated".into(),
                    api_version: "5.2.0".into(),
                    ..Default::default()
                }),
            }),
        }))
    }
}

#[tonic::async_trait]
impl api::time_sync_service_server::TimeSyncService for Spot {
    async fn time_sync_update(
        &self,
        req: Request<api::TimeSyncUpdateRequest>,
    ) -> Reply<api::TimeSyncUpdateResponse> {
        use api::time_sync_state::Status as S;
        let received = self.now();
        let r = req.into_inner();
        let s = &self.shared;
        let header = match s.checked_header(r.header.as_ref(), received) {
            Ok(h) => h,
            Err(h) => {
                return Ok(Response::new(api::TimeSyncUpdateResponse {
                    header: Some(h),
                    ..Default::default()
                }))
            }
        };
        let mut clocks = lock(&s.clocks);
        let id = if !r.clock_identifier.is_empty() && clocks.contains_key(&r.clock_identifier) {
            r.clock_identifier.clone()
        } else {
            let id = format!("kitpick-sim-clock-{}", clocks.len() + 1);
            clocks.insert(id.clone(), api::TimeSyncEstimate::default());
            id
        };
        // Spot's estimate: skew = robot − client clock, from the previous round
        // trip when the client sent one, else from this request's send time.
        let t = |ts: &Option<prost_types::Timestamp>| ts.as_ref().and_then(convert::seconds);
        let estimate = match r.previous_round_trip.as_ref() {
            Some(rt) => match (
                t(&rt.client_tx),
                t(&rt.server_rx),
                t(&rt.server_tx),
                t(&rt.client_rx),
            ) {
                (Some(ctx), Some(srx), Some(stx), Some(crx)) => Some((
                    ((crx - ctx) - (stx - srx)).max(0.0),
                    ((srx - ctx) + (stx - crx)) / 2.0,
                )),
                _ => None,
            },
            None => None,
        }
        .or_else(|| {
            r.header
                .as_ref()
                .and_then(|h| t(&h.request_timestamp))
                .map(|ctx| (0.0, received - ctx))
        });
        let previous = estimate.map(|(rtt, skew)| api::TimeSyncEstimate {
            round_trip_time: Some(convert::duration(rtt)),
            clock_skew: Some(convert::duration(skew)),
        });
        if let Some(p) = &previous {
            clocks.insert(id.clone(), *p);
        }
        let best = clocks.get(&id).cloned().filter(|e| e.clock_skew.is_some());
        let status = if best.is_some() {
            S::Ok
        } else {
            S::MoreSamplesNeeded
        };
        Ok(Response::new(api::TimeSyncUpdateResponse {
            header: Some(header),
            previous_estimate: previous,
            state: Some(api::TimeSyncState {
                best_estimate: best,
                status: status as i32,
                measurement_time: Some(timestamp(received)),
            }),
            clock_identifier: id,
        }))
    }
}

macro_rules! bail_header {
    ($shared:expr, $hdr:expr, $received:expr, $resp:ty) => {
        match $shared.checked_header($hdr, $received) {
            Ok(h) => h,
            Err(h) => {
                return Ok(Response::new(<$resp>::default_with_header(h)));
            }
        }
    };
}

/// Responses that can be made from just an (error) header.
trait WithHeader: Default {
    fn set_header(&mut self, h: api::ResponseHeader);
    fn default_with_header(h: api::ResponseHeader) -> Self {
        let mut r = Self::default();
        r.set_header(h);
        r
    }
}

macro_rules! with_header {
    ($($t:ty),* $(,)?) => {
        $(impl WithHeader for $t {
            fn set_header(&mut self, h: api::ResponseHeader) {
                self.header = Some(h);
            }
        })*
    };
}

with_header!(
    api::GetEstopConfigResponse,
    api::SetEstopConfigResponse,
    api::RegisterEstopEndpointResponse,
    api::DeregisterEstopEndpointResponse,
    api::EstopCheckInResponse,
    api::GetEstopSystemStatusResponse,
    api::AcquireLeaseResponse,
    api::TakeLeaseResponse,
    api::ReturnLeaseResponse,
    api::RetainLeaseResponse,
    api::ListLeasesResponse,
    api::PowerCommandResponse,
    api::PowerCommandFeedbackResponse,
    api::RobotStateResponse,
    api::RobotCommandResponse,
    api::RobotCommandFeedbackResponse,
    api::ListImageSourcesResponse,
    api::GetImageResponse,
);

#[tonic::async_trait]
impl api::estop_service_server::EstopService for Spot {
    async fn register_estop_endpoint(
        &self,
        req: Request<api::RegisterEstopEndpointRequest>,
    ) -> Reply<api::RegisterEstopEndpointResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::RegisterEstopEndpointResponse
        );
        let (status, new_endpoint) = self.shared.model().estop.register(
            r.target_endpoint.as_ref(),
            &r.target_config_id,
            r.new_endpoint.as_ref(),
        );
        Ok(Response::new(api::RegisterEstopEndpointResponse {
            header: Some(header),
            request: Some(r),
            new_endpoint,
            status: status as i32,
        }))
    }

    async fn deregister_estop_endpoint(
        &self,
        req: Request<api::DeregisterEstopEndpointRequest>,
    ) -> Reply<api::DeregisterEstopEndpointResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::DeregisterEstopEndpointResponse
        );
        let status = {
            let mut m = self.shared.model();
            let on = m.motors_on();
            m.estop
                .deregister(r.target_endpoint.as_ref(), &r.target_config_id, on)
        };
        Ok(Response::new(api::DeregisterEstopEndpointResponse {
            header: Some(header),
            request: Some(r),
            status: status as i32,
        }))
    }

    async fn estop_check_in(
        &self,
        req: Request<api::EstopCheckInRequest>,
    ) -> Reply<api::EstopCheckInResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::EstopCheckInResponse
        );
        let (status, challenge) = {
            let mut m = self.shared.model();
            let out = m.estop.check_in(
                r.endpoint.as_ref(),
                r.response,
                r.stop_level,
                Instant::now(),
            );
            // A stop takes effect at once, not at the next simulation step.
            let t = m.sim_time();
            m.advance_to(t, Instant::now());
            out
        };
        Ok(Response::new(api::EstopCheckInResponse {
            header: Some(header),
            request: Some(r),
            challenge,
            status: status as i32,
        }))
    }

    async fn get_estop_config(
        &self,
        req: Request<api::GetEstopConfigRequest>,
    ) -> Reply<api::GetEstopConfigResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::GetEstopConfigResponse
        );
        let active_config = Some(self.shared.model().estop.config());
        Ok(Response::new(api::GetEstopConfigResponse {
            header: Some(header),
            request: Some(r),
            active_config,
        }))
    }

    async fn set_estop_config(
        &self,
        req: Request<api::SetEstopConfigRequest>,
    ) -> Reply<api::SetEstopConfigResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::SetEstopConfigResponse
        );
        let (status, active) = {
            let mut m = self.shared.model();
            let on = m.motors_on();
            let status = m
                .estop
                .set_config(r.config.as_ref(), &r.target_config_id, on);
            (status, m.estop.config())
        };
        Ok(Response::new(api::SetEstopConfigResponse {
            header: Some(header),
            request: Some(r),
            active_config: Some(active),
            status: status as i32,
        }))
    }

    async fn get_estop_system_status(
        &self,
        req: Request<api::GetEstopSystemStatusRequest>,
    ) -> Reply<api::GetEstopSystemStatusResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::GetEstopSystemStatusResponse
        );
        let status = Some(self.shared.model().estop.system_status(Instant::now()));
        Ok(Response::new(api::GetEstopSystemStatusResponse {
            header: Some(header),
            status,
        }))
    }
}

#[tonic::async_trait]
impl api::lease_service_server::LeaseService for Spot {
    async fn acquire_lease(
        &self,
        req: Request<api::AcquireLeaseRequest>,
    ) -> Reply<api::AcquireLeaseResponse> {
        let received = self.now();
        let owner = Self::owner(&req, req.get_ref().header.as_ref());
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::AcquireLeaseResponse
        );
        let mut out = self
            .shared
            .model()
            .lease
            .acquire(&r.resource, owner, Instant::now());
        out.header = Some(header);
        Ok(Response::new(out))
    }

    async fn take_lease(
        &self,
        req: Request<api::TakeLeaseRequest>,
    ) -> Reply<api::TakeLeaseResponse> {
        let received = self.now();
        let owner = Self::owner(&req, req.get_ref().header.as_ref());
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::TakeLeaseResponse
        );
        let mut out = self
            .shared
            .model()
            .lease
            .take(&r.resource, owner, Instant::now());
        out.header = Some(header);
        Ok(Response::new(out))
    }

    async fn return_lease(
        &self,
        req: Request<api::ReturnLeaseRequest>,
    ) -> Reply<api::ReturnLeaseResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::ReturnLeaseResponse
        );
        let status = self.shared.model().lease.give_back(r.lease.as_ref());
        Ok(Response::new(api::ReturnLeaseResponse {
            header: Some(header),
            status: status as i32,
        }))
    }

    async fn list_leases(
        &self,
        req: Request<api::ListLeasesRequest>,
    ) -> Reply<api::ListLeasesResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::ListLeasesResponse
        );
        let resources = self.shared.model().lease.list(Instant::now());
        Ok(Response::new(api::ListLeasesResponse {
            header: Some(header),
            resources,
            resource_tree: Some(api::ResourceTree {
                resource: crate::lease::BODY.into(),
                sub_resources: Vec::new(),
            }),
        }))
    }

    async fn retain_lease(
        &self,
        req: Request<api::RetainLeaseRequest>,
    ) -> Reply<api::RetainLeaseResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::RetainLeaseResponse
        );
        let result = self
            .shared
            .model()
            .lease
            .retain(r.lease.as_ref(), Instant::now());
        Ok(Response::new(api::RetainLeaseResponse {
            header: Some(header),
            lease_use_result: Some(result),
        }))
    }
}

fn lease_ok(r: &api::LeaseUseResult) -> bool {
    r.status == api::lease_use_result::Status::Ok as i32
}

#[tonic::async_trait]
impl api::power_service_server::PowerService for Spot {
    async fn power_command(
        &self,
        req: Request<api::PowerCommandRequest>,
    ) -> Reply<api::PowerCommandResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::PowerCommandResponse
        );
        let mut m = self.shared.model();
        let lease = m.lease.check(r.lease.as_ref(), Instant::now());
        if !lease_ok(&lease) {
            return Ok(Response::new(api::PowerCommandResponse {
                header: Some(header),
                lease_use_result: Some(lease),
                ..Default::default()
            }));
        }
        if ![model::REQUEST_ON_MOTORS, model::REQUEST_OFF_MOTORS].contains(&r.request) {
            drop(m);
            return Ok(Response::new(api::PowerCommandResponse {
                header: Some(self.shared.error_header(
                    r.header.as_ref(),
                    received,
                    api::common_error::Code::InvalidRequest,
                    "only REQUEST_ON_MOTORS and REQUEST_OFF_MOTORS are simulated",
                )),
                lease_use_result: Some(lease),
                ..Default::default()
            }));
        }
        let (status, id) = m.power_command(r.request, Instant::now());
        Ok(Response::new(api::PowerCommandResponse {
            header: Some(header),
            lease_use_result: Some(lease),
            status: status as i32,
            power_command_id: id,
            ..Default::default()
        }))
    }

    async fn power_command_feedback(
        &self,
        req: Request<api::PowerCommandFeedbackRequest>,
    ) -> Reply<api::PowerCommandFeedbackResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::PowerCommandFeedbackResponse
        );
        let status = self
            .shared
            .model()
            .power_feedback(r.power_command_id, Instant::now());
        if status == api::PowerCommandStatus::StatusUnknown {
            return Ok(Response::new(api::PowerCommandFeedbackResponse {
                header: Some(self.shared.error_header(
                    r.header.as_ref(),
                    received,
                    api::common_error::Code::InvalidRequest,
                    format!("unknown power_command_id {}", r.power_command_id),
                )),
                ..Default::default()
            }));
        }
        Ok(Response::new(api::PowerCommandFeedbackResponse {
            header: Some(header),
            status: status as i32,
            blocking_faults: Vec::new(),
        }))
    }
}

#[tonic::async_trait]
impl api::robot_state_service_server::RobotStateService for Spot {
    async fn get_robot_state(
        &self,
        req: Request<api::RobotStateRequest>,
    ) -> Reply<api::RobotStateResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::RobotStateResponse
        );
        let state = self
            .shared
            .state
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        Ok(Response::new(api::RobotStateResponse {
            header: Some(header),
            robot_state: Some((*state).clone()),
        }))
    }
}

#[tonic::async_trait]
impl api::robot_command_service_server::RobotCommandService for Spot {
    async fn robot_command(
        &self,
        req: Request<api::RobotCommandRequest>,
    ) -> Reply<api::RobotCommandResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::RobotCommandResponse
        );
        let has_timesync = lock(&self.shared.clocks).contains_key(&r.clock_identifier);
        let mut m = self.shared.model();
        // Catch up first, so that end times are judged on the current clock.
        m.advance_to(self.shared.clock.sim_now(), Instant::now());
        let lease = m.lease.check(r.lease.as_ref(), Instant::now());
        if !lease_ok(&lease) {
            return Ok(Response::new(api::RobotCommandResponse {
                header: Some(header),
                lease_use_result: Some(lease),
                message: "the command's lease is not the robot's current lease".into(),
                ..Default::default()
            }));
        }
        let out = match m.robot_command(r.command.as_ref(), has_timesync, received) {
            Ok(id) => api::RobotCommandResponse {
                header: Some(header),
                lease_use_result: Some(lease),
                status: api::robot_command_response::Status::Ok as i32,
                message: String::new(),
                robot_command_id: id,
            },
            Err(refusal) => api::RobotCommandResponse {
                header: Some(header),
                lease_use_result: Some(lease),
                status: refusal.status as i32,
                message: refusal.message,
                robot_command_id: 0,
            },
        };
        Ok(Response::new(out))
    }

    async fn robot_command_feedback(
        &self,
        req: Request<api::RobotCommandFeedbackRequest>,
    ) -> Reply<api::RobotCommandFeedbackResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::RobotCommandFeedbackResponse
        );
        let feedback = self.shared.model().feedback(r.robot_command_id);
        match feedback {
            Some(f) => Ok(Response::new(api::RobotCommandFeedbackResponse {
                header: Some(header),
                lease_use_result: None,
                feedback: Some(f),
            })),
            None => Ok(Response::new(api::RobotCommandFeedbackResponse {
                header: Some(self.shared.error_header(
                    r.header.as_ref(),
                    received,
                    api::common_error::Code::InvalidRequest,
                    format!("unknown robot_command_id {}", r.robot_command_id),
                )),
                ..Default::default()
            })),
        }
    }
}

fn image_source(m: &SpotModel, s: &model::Source) -> Option<api::ImageSource> {
    use api::image::{Format, PixelFormat};
    use api::image_source::{
        pinhole_model::CameraIntrinsics, CameraModels, ImageType, PinholeModel,
    };
    let mount = m.driver.robot.camera(s.mount)?;
    let k = &mount.intrinsics;
    Some(api::ImageSource {
        name: s.name.into(),
        cols: k.width as i32,
        rows: k.height as i32,
        depth_scale: if s.depth { 1000.0 } else { 0.0 },
        camera_models: Some(CameraModels::Pinhole(PinholeModel {
            intrinsics: Some(CameraIntrinsics {
                focal_length: Some(api::Vec2 { x: k.fx, y: k.fy }),
                principal_point: Some(api::Vec2 { x: k.cx, y: k.cy }),
                skew: Some(api::Vec2 { x: 0.0, y: 0.0 }),
            }),
        })),
        image_type: if s.depth {
            ImageType::Depth
        } else {
            ImageType::Visual
        } as i32,
        pixel_formats: vec![if s.depth {
            PixelFormat::DepthU16
        } else {
            PixelFormat::GreyscaleU8
        } as i32],
        image_formats: if s.depth {
            vec![Format::Raw as i32]
        } else {
            vec![Format::Jpeg as i32, Format::Raw as i32]
        },
        custom_params: None,
    })
}

/// Renders one image request (the model locked by the caller).
fn render(m: &mut SpotModel, request: &api::ImageRequest) -> api::ImageResponse {
    use api::image::{Format, PixelFormat};
    use api::image_response::Status as S;
    let fail = |status: S| api::ImageResponse {
        status: status as i32,
        ..Default::default()
    };
    let Some(src) = model::source(&request.image_source_name) else {
        return fail(S::UnknownCamera);
    };
    let Some(source) = image_source(m, src) else {
        return fail(S::UnknownCamera);
    };
    let native = if src.depth {
        PixelFormat::DepthU16
    } else {
        PixelFormat::GreyscaleU8
    } as i32;
    let pixel_ok = request.pixel_format == PixelFormat::Unknown as i32
        || request.pixel_format == native
        || request.fallback_formats.contains(&native);
    if !pixel_ok {
        return api::ImageResponse {
            source: Some(source),
            ..fail(S::UnsupportedPixelFormatRequested)
        };
    }
    let format = match Format::try_from(request.image_format) {
        Ok(Format::Unknown) if src.depth => Format::Raw,
        Ok(Format::Unknown) => Format::Jpeg,
        Ok(Format::Raw) => Format::Raw,
        Ok(Format::Jpeg) if !src.depth => Format::Jpeg,
        _ => {
            return api::ImageResponse {
                source: Some(source),
                ..fail(S::UnsupportedImageFormatRequested)
            }
        }
    };
    // Depth may be asked for at 1/n of its resolution (the safety layer's
    // decimated frames), rendered at that resolution.
    let ratio = request.resize_ratio;
    let n = if ratio > 0.0 {
        (1.0 / ratio).round()
    } else {
        0.0
    };
    let decimation = if ratio == 0.0 || ratio == 1.0 {
        1
    } else if src.depth && ratio > 0.0 && ratio < 1.0 && n <= 16.0 && (1.0 / ratio - n).abs() < 1e-6
    {
        n as u32
    } else {
        return api::ImageResponse {
            source: Some(source),
            ..fail(S::UnsupportedResizeRatioRequested)
        };
    };
    let what = match (src.depth, decimation) {
        (false, _) => Capture::Grey,
        (true, 1) => Capture::Depth,
        (true, n) => Capture::DepthDecimated(n),
    };
    let frame = match m.driver.capture(src.camera, what) {
        Ok(f) => f,
        Err(_) => {
            return api::ImageResponse {
                source: Some(source),
                ..fail(S::SourceDataError)
            }
        }
    };
    let mut source = source;
    let (cols, rows, data, stamp) = match frame {
        Frame::Depth(d) => {
            let mut data = Vec::with_capacity(d.cloud.points.len() * 2);
            for p in &d.cloud.points {
                let z = p[2] as f64 * 1000.0;
                let v = if z.is_finite() && z > 0.0 && z < 65535.0 {
                    z.round() as u16
                } else {
                    0
                };
                data.extend_from_slice(&v.to_le_bytes());
            }
            if decimation > 1 {
                // The source as this image was taken: decimated intrinsics.
                let k = d.intrinsics;
                source.cols = k.width as i32;
                source.rows = k.height as i32;
                if let Some(api::image_source::CameraModels::Pinhole(p)) =
                    source.camera_models.as_mut()
                {
                    p.intrinsics = Some(api::image_source::pinhole_model::CameraIntrinsics {
                        focal_length: Some(api::Vec2 { x: k.fx, y: k.fy }),
                        principal_point: Some(api::Vec2 { x: k.cx, y: k.cy }),
                        skew: Some(api::Vec2 { x: 0.0, y: 0.0 }),
                    });
                }
            }
            (d.cloud.width, d.cloud.height, data, d.stamp)
        }
        Frame::Grey(g) => {
            let (w, h) = g.image.dimensions();
            let data = if format == Format::Jpeg {
                let q = if request.quality_percent > 0.0 && request.quality_percent.is_finite() {
                    request.quality_percent.clamp(1.0, 100.0) as u8
                } else {
                    75
                };
                let mut out = Vec::new();
                let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, q);
                if image::ImageEncoder::write_image(
                    enc,
                    g.image.as_raw(),
                    w,
                    h,
                    image::ExtendedColorType::L8,
                )
                .is_err()
                {
                    return api::ImageResponse {
                        source: Some(source),
                        ..fail(S::ImageDataError)
                    };
                }
                out
            } else {
                g.image.into_raw()
            };
            (w as usize, h as usize, data, g.stamp)
        }
    };
    api::ImageResponse {
        shot: Some(api::ImageCapture {
            acquisition_time: Some(timestamp(m.epoch + stamp)),
            transforms_snapshot: Some(m.snapshot()),
            frame_name_image_sensor: src.frame.into(),
            image: Some(api::Image {
                cols: cols as i32,
                rows: rows as i32,
                data,
                format: format as i32,
                pixel_format: native,
            }),
            capture_params: None,
        }),
        source: Some(source),
        status: S::Ok as i32,
        custom_param_error: None,
    }
}

/// One line of ground truth: the robot time and, for every container
/// within 1.5 m of the hand, its true grasp pose in kitpick's base frame.
fn write_truth(m: &SpotModel, log: &Mutex<std::fs::File>) {
    use std::io::Write;
    let r = &m.driver.robot;
    let w = &m.driver.world;
    let hand = r.t_world_hand().translation.vector;
    let mut grasps = Vec::new();
    for (i, c) in w.containers.iter().enumerate() {
        let g = w.t_world_grasp(i);
        if (g.translation.vector - hand).norm() > 1.5 {
            continue;
        }
        let t = r.t_world_base.inverse() * g;
        let (p, q) = (t.translation.vector, t.rotation.quaternion());
        grasps.push(format!(
            "{{\"label\":{:?},\"position\":[{},{},{}],\"orientation_xyzw\":[{},{},{},{}]}}",
            c.label, p.x, p.y, p.z, q.i, q.j, q.k, q.w
        ));
    }
    let line = format!(
        "{{\"robot_time\":{},\"grasps\":[{}]}}\n",
        m.robot_time(),
        grasps.join(",")
    );
    // A test aid: a failed write loses a line of truth, never a served image.
    let _ = lock(log).write_all(line.as_bytes());
}

#[tonic::async_trait]
impl api::image_service_server::ImageService for Spot {
    async fn list_image_sources(
        &self,
        req: Request<api::ListImageSourcesRequest>,
    ) -> Reply<api::ListImageSourcesResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::ListImageSourcesResponse
        );
        let m = self.shared.model();
        Ok(Response::new(api::ListImageSourcesResponse {
            header: Some(header),
            image_sources: model::SOURCES
                .iter()
                .filter_map(|s| image_source(&m, s))
                .collect(),
            transforms_snapshot: Some(m.snapshot()),
        }))
    }

    async fn get_image(&self, req: Request<api::GetImageRequest>) -> Reply<api::GetImageResponse> {
        let received = self.now();
        let r = req.into_inner();
        let header = bail_header!(
            self.shared,
            r.header.as_ref(),
            received,
            api::GetImageResponse
        );
        if r.image_requests.len() > MAX_IMAGE_REQUESTS {
            return Ok(Response::new(api::GetImageResponse {
                header: Some(self.shared.error_header(
                    r.header.as_ref(),
                    received,
                    api::common_error::Code::InvalidRequest,
                    format!("at most {MAX_IMAGE_REQUESTS} image requests per call"),
                )),
                image_responses: Vec::new(),
            }));
        }
        let shared = self.shared.clone();
        // Rendering takes milliseconds: off the async workers.
        let responses = tokio::task::spawn_blocking(move || {
            let mut m = shared.model();
            m.advance_to(shared.clock.sim_now(), Instant::now());
            let out = r
                .image_requests
                .iter()
                .map(|q| render(&mut m, q))
                .collect::<Vec<_>>();
            if let Some(log) = &shared.truth_log {
                for (q, resp) in r.image_requests.iter().zip(&out) {
                    let full = q.resize_ratio == 0.0 || q.resize_ratio == 1.0;
                    if q.image_source_name == "hand_depth" && full && resp.status == 1 {
                        write_truth(&m, log);
                    }
                }
            }
            out
        })
        .await
        .map_err(|e| Status::internal(format!("image rendering failed: {e}")))?;
        Ok(Response::new(api::GetImageResponse {
            header: Some(header),
            image_responses: responses,
        }))
    }
}
