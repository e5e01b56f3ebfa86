//! Eight clients polling `GetRobotState` at 50 Hz each for 10 s (the
//! target: no missed deadline, i.e. every answer within its 20 ms period),
//! then the same while a ninth client fetches the hand depth and a body
//! greyscale image back to back. Prints latency percentiles and misses.

mod common;

use std::time::{Duration, Instant};

const CLIENTS: usize = 8;
const RATE_HZ: f64 = 50.0;
const SECONDS: f64 = 10.0;

async fn poll(served: &common::Served) -> (Vec<f64>, usize) {
    let period = Duration::from_secs_f64(1.0 / RATE_HZ);
    let mut tasks = Vec::new();
    for _ in 0..CLIENTS {
        let mut client = served.state_client().await;
        tasks.push(tokio::spawn(async move {
            let mut ticker = tokio::time::interval(period);
            ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            let mut latencies = Vec::new();
            let mut missed = 0;
            let t0 = Instant::now();
            while t0.elapsed().as_secs_f64() < SECONDS {
                ticker.tick().await;
                let t = Instant::now();
                let ok = client
                    .get_robot_state(kitpick_spot_api::api::RobotStateRequest {
                        header: common::header(),
                    })
                    .await
                    .is_ok();
                let dt = t.elapsed();
                if !ok || dt > period {
                    missed += 1;
                }
                latencies.push(dt.as_secs_f64() * 1e3);
            }
            (latencies, missed)
        }));
    }
    let mut all = Vec::new();
    let mut missed = 0;
    for t in tasks {
        let (l, m) = t.await.unwrap();
        all.extend(l);
        missed += m;
    }
    all.sort_by(f64::total_cmp);
    (all, missed)
}

fn report(what: &str, latencies: &[f64], missed: usize) {
    let p = |q: f64| latencies[((latencies.len() - 1) as f64 * q) as usize];
    println!(
        "{what}: {} polls, {missed} missed deadlines (> 20 ms); latency median {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        latencies.len(),
        p(0.5),
        p(0.99),
        p(1.0)
    );
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` runs it briefly as a smoke test.
    if std::env::args().any(|a| a == "--test") {
        return;
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let served = common::serve().await;
        let (l, m) = poll(&served).await;
        report("8 clients x 50 Hz GetRobotState", &l, m);
        let mut image = served.image_client().await;
        let images = tokio::spawn(async move {
            let t0 = Instant::now();
            let mut n = 0;
            while t0.elapsed().as_secs_f64() < SECONDS {
                for s in ["hand_depth", "frontleft_fisheye_image"] {
                    let _ = image.get_image(common::image_request(s)).await;
                    n += 1;
                }
            }
            n
        });
        let (l, m) = poll(&served).await;
        let n = images.await.unwrap();
        report(
            &format!("same, with a client fetching images back to back ({n} images)"),
            &l,
            m,
        );
        served.running.shutdown().await.unwrap();
    });
}
