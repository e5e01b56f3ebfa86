//! Command-to-motion latency over loopback (target ≤ 50 ms): the driver
//! sends a base velocity command to the served simulator, which is watched
//! in-process until its base moves; and the CPU the driver spends per call.

use std::time::{Duration, Instant};

use kitpick_robot::Robot;
use kitpick_spot::{EstopMode, SpotConfig, SpotRobot};

fn main() {
    if std::env::args().any(|a| a == "--test") {
        return;
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let served = rt
        .block_on(kitpick_spot_sim::start(kitpick_spot_sim::ServeConfig {
            addr: "127.0.0.1:0".parse().unwrap(),
            scenario: kitpick_sim::Scenario::default_scenario(),
            seed: 1,
            time_scale: 1.0,
            clock_skew: 0.0,
            credentials: kitpick_spot_sim::Credentials {
                user: "user".into(),
                password: "pw".into(),
                token_lifetime: Duration::from_secs(3600),
            },
            tls_dir: std::env::temp_dir().join(format!("kitpick-latency-{}", std::process::id())),
            lease_stale_after: Duration::from_secs(5),
            truth_log: None,
        }))
        .unwrap();
    let mut robot = SpotRobot::connect(&SpotConfig {
        url: format!("spot://{}", served.addr).parse().unwrap(),
        ca_pem: served.ca_pem.clone(),
        user: "user".into(),
        password: "pw".into(),
        client_name: "latency".into(),
        take_lease: false,
        estop: EstopMode::SelfManaged { timeout: 9.0 },
    })
    .unwrap();
    let mut latencies = Vec::new();
    for i in 0..30 {
        let v = if i % 2 == 0 { 0.2 } else { -0.2 };
        let t = Instant::now();
        robot.command_base_velocity(v, 0.0, 0.0);
        loop {
            let moving = served.shared.model().driver.robot.velocity()[0] * v > 0.0;
            if moving {
                break;
            }
            assert!(
                t.elapsed() < Duration::from_secs(2),
                "the base did not move"
            );
            std::thread::sleep(Duration::from_micros(200));
        }
        latencies.push(t.elapsed().as_secs_f64() * 1e3);
        robot.stop();
        std::thread::sleep(Duration::from_millis(300));
    }
    latencies.sort_by(f64::total_cmp);
    println!(
        "command-to-motion over loopback: median {:.1} ms, max {:.1} ms ({} commands; the stepper runs every {} ms)",
        latencies[latencies.len() / 2],
        latencies[latencies.len() - 1],
        latencies.len(),
        kitpick_spot_sim::STEP_PERIOD.as_millis()
    );
    let n = 200;
    let t = Instant::now();
    for _ in 0..n {
        let _ = robot.state();
    }
    println!(
        "Robot::state() over the wire: {:.2} ms per call (3 RPCs)",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    robot.close(true).unwrap();
    rt.block_on(served.shutdown()).unwrap();
}
