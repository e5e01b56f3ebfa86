//! The robot clock as seen from the driver: time sync rounds give, for a
//! moment of the local clock, the skew to the robot clock (`robot = local +
//! skew`, Spot's convention). The skew of a real robot drifts slowly; a
//! served simulator with a time scale runs its clock faster, so the skew is
//! fitted as a straight line over the last rounds (offset and rate), which
//! covers both.

use std::collections::VecDeque;

/// Rounds kept for the fit.
const KEEP: usize = 12;

/// One time sync round.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Round {
    /// Local clock when the request left, seconds.
    pub client_tx: f64,
    /// Robot clock when the request arrived.
    pub server_rx: f64,
    /// Robot clock when the response left.
    pub server_tx: f64,
    /// Local clock when the response arrived.
    pub client_rx: f64,
}

impl Round {
    /// Robot minus local clock at the round's middle, seconds.
    pub fn skew(&self) -> f64 {
        ((self.server_rx - self.client_tx) + (self.server_tx - self.client_rx)) / 2.0
    }

    /// Network round trip (excluding the server's time), seconds.
    pub fn round_trip(&self) -> f64 {
        (self.client_rx - self.client_tx) - (self.server_tx - self.server_rx)
    }

    /// Local time of the round's middle.
    pub fn local_mid(&self) -> f64 {
        (self.client_tx + self.client_rx) / 2.0
    }
}

/// The fitted relation between the local and the robot clock.
#[derive(Debug, Clone, Default)]
pub struct ClockEstimate {
    rounds: VecDeque<Round>,
    /// Skew at `local0` and its rate (seconds of skew per local second).
    fit: Option<(f64, f64, f64)>,
}

impl ClockEstimate {
    /// Adds a round and refits.
    pub fn add(&mut self, r: Round) {
        if !(r.round_trip().is_finite() && r.skew().is_finite()) {
            return;
        }
        self.rounds.push_back(r);
        while self.rounds.len() > KEEP {
            self.rounds.pop_front();
        }
        let n = self.rounds.len() as f64;
        let local0 = self.rounds.back().map(|r| r.local_mid()).unwrap_or(0.0);
        let xs: Vec<f64> = self.rounds.iter().map(|r| r.local_mid() - local0).collect();
        let ys: Vec<f64> = self.rounds.iter().map(|r| r.skew()).collect();
        let mx = xs.iter().sum::<f64>() / n;
        let my = ys.iter().sum::<f64>() / n;
        let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
        let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
        // Fit a rate only over a span long enough to tell it from noise.
        let rate = if self.rounds.len() >= 3 && sxx > 0.05 {
            sxy / sxx
        } else {
            0.0
        };
        self.fit = Some((local0, my - rate * mx, rate));
    }

    /// Whether a round has been seen.
    pub fn synced(&self) -> bool {
        self.fit.is_some()
    }

    /// Skew at local time `t`.
    pub fn skew_at(&self, t: f64) -> Option<f64> {
        self.fit.map(|(l0, s0, rate)| s0 + rate * (t - l0))
    }

    /// Robot clock at local time `t`.
    pub fn robot_time(&self, t: f64) -> Option<f64> {
        self.skew_at(t).map(|s| t + s)
    }

    /// Local time at robot time `r`.
    pub fn local_time(&self, r: f64) -> Option<f64> {
        // r = t + s0 + rate (t - l0)  =>  t = (r - s0 + rate l0) / (1 + rate)
        self.fit
            .map(|(l0, s0, rate)| (r - s0 + rate * l0) / (1.0 + rate))
    }

    /// Robot seconds per local second.
    pub fn rate(&self) -> f64 {
        self.fit.map(|f| 1.0 + f.2).unwrap_or(1.0).max(1e-3)
    }

    /// The last round trip, seconds.
    pub fn last_round_trip(&self) -> Option<f64> {
        self.rounds.back().map(|r| r.round_trip())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round(local: f64, skew: f64, scale: f64) -> Round {
        // A robot clock running `scale` times faster, `skew` ahead at local 0.
        let robot = |t: f64| skew + t * scale;
        Round {
            client_tx: local,
            server_rx: robot(local + 0.0001),
            server_tx: robot(local + 0.0002),
            client_rx: local + 0.0003,
        }
    }

    #[test]
    fn constant_skew() {
        let mut c = ClockEstimate::default();
        c.add(round(100.0, 3.7, 1.0));
        assert!((c.skew_at(100.0).unwrap() - 3.7).abs() < 1e-6);
        assert!((c.robot_time(200.0).unwrap() - 203.7).abs() < 1e-6);
        assert!((c.local_time(203.7).unwrap() - 200.0).abs() < 1e-6);
    }

    #[test]
    fn a_faster_robot_clock_is_followed() {
        let mut c = ClockEstimate::default();
        for i in 0..10 {
            c.add(round(1000.0 + i as f64 * 0.25, -5.0, 20.0));
        }
        let t = 1003.0;
        assert!((c.robot_time(t).unwrap() - (-5.0 + 20.0 * t)).abs() < 1e-3);
        assert!((c.rate() - 20.0).abs() < 1e-3);
        let r = -5.0 + 20.0 * 1004.0;
        assert!((c.local_time(r).unwrap() - 1004.0).abs() < 1e-4);
    }
}
