//! A served robot and logged-in clients for the benchmarks.

use std::time::Duration;

use kitpick_spot_api::api;
use kitpick_spot_api::client::{self, Authed, Bearer};

/// The served robot and a token.
pub struct Served {
    pub running: kitpick_spot_sim::Running,
    pub address: String,
    pub ca: String,
    pub bearer: Bearer,
}

pub async fn serve() -> Served {
    let dir = std::env::temp_dir().join(format!("kitpick-spot-bench-{}", std::process::id()));
    let running = kitpick_spot_sim::start(kitpick_spot_sim::ServeConfig {
        addr: "127.0.0.1:0".parse().unwrap(),
        scenario: kitpick_sim::Scenario::default_scenario(),
        seed: 1,
        time_scale: 1.0,
        clock_skew: 0.0,
        credentials: kitpick_spot_sim::Credentials {
            user: "user".into(),
            password: "bench".into(),
            token_lifetime: Duration::from_secs(3600),
        },
        tls_dir: dir,
        lease_stale_after: Duration::from_secs(5),
        truth_log: None,
    })
    .await
    .expect("serve");
    let address = running.addr.to_string();
    let ca = running.ca_pem.clone();
    let mut auth = api::auth_service_client::AuthServiceClient::new(
        client::channel(&address, &ca, "auth.spot.robot")
            .await
            .unwrap(),
    );
    let token = auth
        .get_auth_token(api::GetAuthTokenRequest {
            header: header(),
            username: "user".into(),
            password: "bench".into(),
            token: String::new(),
        })
        .await
        .unwrap()
        .into_inner()
        .token;
    Served {
        running,
        address,
        ca,
        bearer: Bearer::new(&token),
    }
}

pub fn header() -> Option<api::RequestHeader> {
    client::header("kitpick-bench", client::unix_now())
}

impl Served {
    pub async fn state_client(
        &self,
    ) -> api::robot_state_service_client::RobotStateServiceClient<Authed> {
        api::robot_state_service_client::RobotStateServiceClient::with_interceptor(
            client::channel(&self.address, &self.ca, "state.spot.robot")
                .await
                .unwrap(),
            self.bearer.clone(),
        )
    }

    pub async fn image_client(&self) -> api::image_service_client::ImageServiceClient<Authed> {
        api::image_service_client::ImageServiceClient::with_interceptor(
            client::channel(&self.address, &self.ca, "api.spot.robot")
                .await
                .unwrap(),
            self.bearer.clone(),
        )
        .max_decoding_message_size(client::MAX_MESSAGE_SIZE)
    }
}

pub fn image_request(source: &str) -> api::GetImageRequest {
    api::GetImageRequest {
        header: header(),
        image_requests: vec![api::ImageRequest {
            image_source_name: source.into(),
            quality_percent: 75.0,
            ..Default::default()
        }],
    }
}
