//! Spot's software E-Stop: a configuration of endpoints, each of which must
//! check in (answering the robot's last challenge with its bitwise
//! complement) within its timeout, or the robot's motors are cut. The system
//! stop level is the most severe of the endpoints' levels; with no endpoint
//! configured the robot counts as stopped, as a real Spot does.
//!
//! Timeouts run on the wall clock, not the simulated one: they guard the
//! link to the operator, which the time scale does not speed up.

use std::time::{Duration, Instant};

use kitpick_spot_api::api;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use api::EstopStopLevel as Level;

/// Severity order of stop levels (higher = more severe).
fn severity(level: i32) -> u8 {
    match Level::try_from(level) {
        Ok(Level::EstopLevelNone) => 0,
        Ok(Level::EstopLevelSettleThenCut) => 1,
        _ => 2,
    }
}

#[derive(Debug, Clone)]
struct Endpoint {
    spec: api::EstopEndpoint,
    timeout: Duration,
    registered: bool,
    challenge: Option<u64>,
    last_valid: Option<Instant>,
    level: i32,
}

impl Endpoint {
    fn effective_level(&self, now: Instant) -> (i32, Option<Duration>) {
        match self.last_valid {
            Some(t) if self.registered => {
                let since = now.duration_since(t);
                if since > self.timeout {
                    (Level::EstopLevelCut as i32, Some(since))
                } else {
                    (self.level, Some(since))
                }
            }
            _ => (Level::EstopLevelCut as i32, None),
        }
    }
}

/// E-Stop bookkeeping.
#[derive(Debug)]
pub struct EstopState {
    config_id: u64,
    endpoints: Vec<Endpoint>,
    next_endpoint_id: u64,
    rng: ChaCha8Rng,
}

impl EstopState {
    /// An empty configuration; `seed` fixes the challenges.
    pub fn new(seed: u64) -> Self {
        Self {
            config_id: 1,
            endpoints: Vec::new(),
            next_endpoint_id: 1,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xE570),
        }
    }

    /// The active configuration.
    pub fn config(&self) -> api::EstopConfig {
        api::EstopConfig {
            endpoints: self.endpoints.iter().map(|e| e.spec.clone()).collect(),
            unique_id: self.config_id.to_string(),
        }
    }

    /// `SetEstopConfig` (refused with the motors on, as on a real robot).
    pub fn set_config(
        &mut self,
        config: Option<&api::EstopConfig>,
        target_config_id: &str,
        motors_on: bool,
    ) -> api::set_estop_config_response::Status {
        use api::set_estop_config_response::Status;
        if motors_on {
            return Status::MotorsOn;
        }
        if target_config_id != self.config_id.to_string() {
            return Status::InvalidId;
        }
        let Some(config) = config else {
            return Status::InvalidId;
        };
        let mut endpoints = Vec::new();
        for e in &config.endpoints {
            let mut spec = e.clone();
            spec.unique_id = self.next_endpoint_id.to_string();
            self.next_endpoint_id += 1;
            let timeout = spec
                .timeout
                .as_ref()
                .and_then(kitpick_spot_api::convert::duration_seconds)
                .filter(|t| *t > 0.0 && *t < 1e6)
                .map(Duration::from_secs_f64)
                .unwrap_or(Duration::ZERO);
            endpoints.push(Endpoint {
                spec,
                timeout,
                registered: false,
                challenge: None,
                last_valid: None,
                level: Level::EstopLevelCut as i32,
            });
        }
        self.endpoints = endpoints;
        self.config_id += 1;
        Status::Success
    }

    /// `RegisterEstopEndpoint`: fills the configured slot `target` with `new`.
    pub fn register(
        &mut self,
        target: Option<&api::EstopEndpoint>,
        target_config_id: &str,
        new: Option<&api::EstopEndpoint>,
    ) -> (
        api::register_estop_endpoint_response::Status,
        Option<api::EstopEndpoint>,
    ) {
        use api::register_estop_endpoint_response::Status;
        if target_config_id != self.config_id.to_string() {
            return (Status::ConfigMismatch, None);
        }
        let (Some(target), Some(new)) = (target, new) else {
            return (Status::InvalidEndpoint, None);
        };
        let timeout = new
            .timeout
            .as_ref()
            .and_then(kitpick_spot_api::convert::duration_seconds)
            .filter(|t| *t > 0.0 && *t < 1e6);
        let Some(timeout) = timeout else {
            return (Status::InvalidEndpoint, None);
        };
        let Some(slot) = self.endpoints.iter_mut().find(|e| {
            e.spec.role == target.role
                && (target.unique_id.is_empty() || e.spec.unique_id == target.unique_id)
        }) else {
            return (Status::EndpointMismatch, None);
        };
        let mut spec = new.clone();
        if spec.unique_id.is_empty() {
            spec.unique_id = self.next_endpoint_id.to_string();
            self.next_endpoint_id += 1;
        }
        slot.spec = spec.clone();
        slot.timeout = Duration::from_secs_f64(timeout);
        slot.registered = true;
        slot.challenge = None;
        slot.last_valid = None;
        slot.level = Level::EstopLevelCut as i32;
        (Status::Success, Some(spec))
    }

    /// `DeregisterEstopEndpoint` (refused with the motors on).
    pub fn deregister(
        &mut self,
        target: Option<&api::EstopEndpoint>,
        target_config_id: &str,
        motors_on: bool,
    ) -> api::deregister_estop_endpoint_response::Status {
        use api::deregister_estop_endpoint_response::Status;
        if motors_on {
            return Status::MotorsOn;
        }
        if target_config_id != self.config_id.to_string() {
            return Status::ConfigMismatch;
        }
        let Some(target) = target else {
            return Status::EndpointMismatch;
        };
        match self
            .endpoints
            .iter_mut()
            .find(|e| e.registered && e.spec.unique_id == target.unique_id)
        {
            Some(e) => {
                e.registered = false;
                e.last_valid = None;
                Status::Success
            }
            None => Status::EndpointMismatch,
        }
    }

    /// `EstopCheckIn`: returns the status and the next challenge.
    pub fn check_in(
        &mut self,
        endpoint: Option<&api::EstopEndpoint>,
        response: u64,
        stop_level: i32,
        now: Instant,
    ) -> (api::estop_check_in_response::Status, u64) {
        use api::estop_check_in_response::Status;
        let next: u64 = self.rng.gen();
        let Some(endpoint) = endpoint else {
            return (Status::EndpointUnknown, next);
        };
        let Some(e) = self
            .endpoints
            .iter_mut()
            .find(|e| e.registered && e.spec.unique_id == endpoint.unique_id)
        else {
            return (Status::EndpointUnknown, next);
        };
        let valid = e.challenge.is_some_and(|c| response == !c);
        e.challenge = Some(next);
        if !valid {
            return (Status::IncorrectChallengeResponse, next);
        }
        if Level::try_from(stop_level).is_err() || stop_level == Level::EstopLevelUnknown as i32 {
            // An unknown level counts as the most severe one.
            e.level = Level::EstopLevelCut as i32;
        } else {
            e.level = stop_level;
        }
        e.last_valid = Some(now);
        (Status::Ok, next)
    }

    /// The system stop level and a reason for anything but `NONE`.
    pub fn level(&self, now: Instant) -> (i32, String) {
        if self.endpoints.is_empty() {
            return (
                Level::EstopLevelCut as i32,
                "no E-Stop endpoint is configured".into(),
            );
        }
        let mut worst = (Level::EstopLevelNone as i32, String::new());
        for e in &self.endpoints {
            let (level, since) = e.effective_level(now);
            if severity(level) > severity(worst.0) {
                let why = match (e.registered, since) {
                    (false, _) => format!("E-Stop endpoint '{}' is not registered", e.spec.name),
                    (true, None) => format!("E-Stop endpoint '{}' has not checked in", e.spec.name),
                    (true, Some(s)) if s > e.timeout => format!(
                        "E-Stop endpoint '{}' missed its check-in ({:.1} s > {:.1} s timeout)",
                        e.spec.name,
                        s.as_secs_f64(),
                        e.timeout.as_secs_f64()
                    ),
                    (true, Some(_)) => {
                        format!("E-Stop endpoint '{}' stopped the robot", e.spec.name)
                    }
                };
                worst = (level, why);
            }
        }
        worst
    }

    /// `GetEstopSystemStatus`.
    pub fn system_status(&self, now: Instant) -> api::EstopSystemStatus {
        let (stop_level, stop_level_details) = self.level(now);
        api::EstopSystemStatus {
            endpoints: self
                .endpoints
                .iter()
                .map(|e| {
                    let (level, since) = e.effective_level(now);
                    api::EstopEndpointWithStatus {
                        endpoint: Some(e.spec.clone()),
                        stop_level: level,
                        time_since_valid_response: since
                            .map(|s| kitpick_spot_api::convert::duration(s.as_secs_f64())),
                    }
                })
                .collect(),
            stop_level,
            stop_level_details,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn endpoint(timeout: f64) -> api::EstopEndpoint {
        api::EstopEndpoint {
            role: "PDB_rooted".into(),
            name: "kitpick".into(),
            timeout: Some(kitpick_spot_api::convert::duration(timeout)),
            ..Default::default()
        }
    }

    #[test]
    fn simple_setup_and_challenge_response() {
        let t0 = Instant::now();
        let mut s = EstopState::new(1);
        assert_eq!(s.level(t0).0, Level::EstopLevelCut as i32);
        let id = s.config().unique_id;
        let config = api::EstopConfig {
            endpoints: vec![endpoint(9.0)],
            unique_id: String::new(),
        };
        assert_eq!(
            s.set_config(Some(&config), &id, false),
            api::set_estop_config_response::Status::Success
        );
        let active = s.config();
        let spec = active.endpoints[0].clone();
        let (st, registered) = s.register(
            Some(&api::EstopEndpoint {
                role: "PDB_rooted".into(),
                ..Default::default()
            }),
            &active.unique_id,
            Some(&spec),
        );
        assert_eq!(st, api::register_estop_endpoint_response::Status::Success);
        let ep = registered.unwrap();
        // The first check-in has no challenge to answer.
        let (st, c) = s.check_in(Some(&ep), 0, Level::EstopLevelCut as i32, t0);
        assert_eq!(
            st,
            api::estop_check_in_response::Status::IncorrectChallengeResponse
        );
        let (st, c2) = s.check_in(Some(&ep), !c, Level::EstopLevelNone as i32, t0);
        assert_eq!(st, api::estop_check_in_response::Status::Ok);
        assert_eq!(s.level(t0).0, Level::EstopLevelNone as i32);
        // A wrong answer is refused.
        let (st, _) = s.check_in(Some(&ep), c2, Level::EstopLevelNone as i32, t0);
        assert_eq!(
            st,
            api::estop_check_in_response::Status::IncorrectChallengeResponse
        );
        // A missed check-in cuts.
        let later = t0 + Duration::from_secs(10);
        let (level, why) = s.level(later);
        assert_eq!(level, Level::EstopLevelCut as i32);
        assert!(why.contains("missed its check-in"), "{why}");
    }

    #[test]
    fn zero_timeout_endpoints_are_invalid() {
        let mut s = EstopState::new(1);
        let id = s.config().unique_id;
        let config = api::EstopConfig {
            endpoints: vec![endpoint(9.0)],
            unique_id: String::new(),
        };
        s.set_config(Some(&config), &id, false);
        let active = s.config();
        let (st, _) = s.register(
            Some(&active.endpoints[0]),
            &active.unique_id,
            Some(&endpoint(0.0)),
        );
        assert_eq!(
            st,
            api::register_estop_endpoint_response::Status::InvalidEndpoint
        );
    }
}
