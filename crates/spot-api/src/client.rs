//! What every client of a Spot needs before its first call: a TLS channel
//! per service authority (the robot routes by the TLS server name, so
//! `state.spot.robot`, `command.spot.robot`, … each get their own channel to
//! the same address), the user token as `authorization: Bearer …` metadata,
//! and the request header.

use std::sync::{Arc, RwLock};

use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use crate::api;

/// Spot's message size limit, bytes.
pub const MAX_MESSAGE_SIZE: usize = 100 * 1024 * 1024;

/// A channel to `address` (`host:port`) for the service `authority`,
/// trusting only `ca_pem` (the robot's CA certificate).
pub async fn channel(
    address: &str,
    ca_pem: &str,
    authority: &str,
) -> Result<Channel, tonic::transport::Error> {
    Endpoint::from_shared(format!("https://{address}"))?
        .tls_config(
            ClientTlsConfig::new()
                .ca_certificate(Certificate::from_pem(ca_pem))
                .domain_name(authority),
        )?
        .tcp_nodelay(true)
        .connect_timeout(std::time::Duration::from_secs(5))
        .connect()
        .await
}

/// The user token, shared by every client of one robot and replaced on refresh.
#[derive(Debug, Clone, Default)]
pub struct Bearer(Arc<RwLock<String>>);

impl Bearer {
    /// A bearer for `token`.
    pub fn new(token: &str) -> Self {
        Self(Arc::new(RwLock::new(token.to_string())))
    }

    /// Replaces the token (after a refresh).
    pub fn set(&self, token: &str) {
        *self.0.write().unwrap_or_else(|e| e.into_inner()) = token.to_string();
    }

    /// The current token.
    pub fn token(&self) -> String {
        self.0.read().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

impl tonic::service::Interceptor for Bearer {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        let value = format!("Bearer {}", self.token())
            .parse()
            .map_err(|_| tonic::Status::unauthenticated("the user token is not valid metadata"))?;
        req.metadata_mut().insert("authorization", value);
        Ok(req)
    }
}

/// A channel with the bearer token on every call.
pub type Authed = tonic::service::interceptor::InterceptedService<Channel, Bearer>;

/// A request header stamped with `time` (seconds on the client's clock).
pub fn header(client_name: &str, time: f64) -> Option<api::RequestHeader> {
    let seconds = time.floor();
    Some(api::RequestHeader {
        request_timestamp: Some(prost_types::Timestamp {
            seconds: seconds as i64,
            nanos: ((time - seconds) * 1e9).clamp(0.0, 999_999_999.0) as i32,
        }),
        client_name: client_name.to_string(),
        disable_rpc_logging: false,
    })
}

/// The host's clock, UNIX seconds.
pub fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}
