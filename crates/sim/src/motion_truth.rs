//! Ground truth the evaluation holds the safety layer to while the robot
//! moves: how long the robot was commanded to move (its base or its arm)
//! while a person stood within a radius (the protective distance) of the
//! base. Protective stops alone cannot show a person the safety layer did
//! not see: this can.

use serde::{Deserialize, Serialize};

/// The robot's motion under a command during one visit of a person inside
/// the radius, up to a protective stop (a visit the robot stops in, then
/// moves on in, gives two).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NearMotion {
    /// Start of the first commanded step, simulation seconds.
    pub start_s: f64,
    /// End of the last commanded step, simulation seconds.
    pub end_s: f64,
    /// Seconds the robot was commanded to move in it (steps between its
    /// motions, e.g. while it takes an image, do not count).
    pub commanded_s: f64,
    /// The nearest the person came while the robot was commanded to move
    /// (horizontal distance from the base's origin to their nearest body
    /// part), metres.
    pub nearest_m: f64,
}

impl std::fmt::Display for NearMotion {
    /// One line for the terminal and the report.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "at {:.2}–{:.2} s: {:.2} s under a command, a person {:.2} m away",
            self.start_s, self.end_s, self.commanded_s, self.nearest_m
        )
    }
}

/// Collects [`NearMotion`] step by step.
#[derive(Debug, Clone)]
pub struct MotionWatch {
    radius: f64,
    open: Option<NearMotion>,
    done: Vec<NearMotion>,
}

impl MotionWatch {
    /// Watches for people within `radius` metres of the base.
    pub fn new(radius: f64) -> Self {
        Self {
            radius,
            open: None,
            done: Vec::new(),
        }
    }

    /// One simulation step from `start_s` to `end_s`: whether the robot was
    /// commanded to move during it, and the nearest person at its end (None:
    /// nobody present).
    pub fn step(&mut self, start_s: f64, end_s: f64, commanded: bool, nearest: Option<f64>) {
        match nearest.filter(|&d| d < self.radius) {
            None => self.close(),
            Some(d) if commanded => {
                let s = self.open.get_or_insert(NearMotion {
                    start_s,
                    end_s,
                    commanded_s: 0.0,
                    nearest_m: d,
                });
                s.end_s = end_s;
                s.commanded_s += end_s - start_s;
                s.nearest_m = s.nearest_m.min(d);
            }
            // Inside but standing still: the visit goes on.
            Some(_) => {}
        }
    }

    /// The robot was told to stop (a protective stop, or any other).
    pub fn stopped(&mut self) {
        self.close();
    }

    fn close(&mut self) {
        self.done.extend(self.open.take());
    }

    /// What was collected so far, in time order (an open one included).
    pub fn motions(&self) -> Vec<NearMotion> {
        let mut v = self.done.clone();
        v.extend(self.open);
        v
    }
}

/// A kit's commanded motion with a person inside the protective distance.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NearMotionSummary {
    /// Seconds of it in all.
    pub seconds: f64,
    /// The nearest a person came while the robot was commanded to move,
    /// metres (None: nobody came inside the distance).
    pub nearest_m: Option<f64>,
    /// The late ones, in time order: motions (see [`NearMotion`]) of more
    /// than `late_after_s` under a command, in which the safety layer let at
    /// least one whole check go by with the person inside the distance, or
    /// did not see them at all.
    pub late: Vec<NearMotion>,
}

impl NearMotionSummary {
    /// The summary of `motions`, counting those commanded for longer than
    /// `late_after_s` as late.
    pub fn of(motions: &[NearMotion], late_after_s: f64) -> Self {
        Self {
            seconds: motions.iter().map(|m| m.commanded_s).sum(),
            nearest_m: motions.iter().map(|m| m.nearest_m).min_by(f64::total_cmp),
            late: motions
                .iter()
                .filter(|m| m.commanded_s > late_after_s + 1e-9)
                .copied()
                .collect(),
        }
    }

    /// The nearest a person came during a late motion, metres.
    pub fn nearest_late_m(&self) -> Option<f64> {
        self.late.iter().map(|m| m.nearest_m).min_by(f64::total_cmp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_visit_gives_one_motion_per_stop_and_only_commanded_steps_count() {
        let mut w = MotionWatch::new(2.0);
        let mut t = 0.0;
        let mut step = |w: &mut MotionWatch, commanded: bool, d: Option<f64>| {
            w.step(t, t + 0.05, commanded, d);
            t += 0.05;
        };
        step(&mut w, true, Some(2.5)); // outside
        step(&mut w, true, Some(1.9)); // a visit begins under a command
        step(&mut w, false, Some(1.5)); // standing still: not counted, not ended
        step(&mut w, true, Some(1.4));
        w.stopped(); // a protective stop ends the first motion
        step(&mut w, false, Some(1.3));
        step(&mut w, true, Some(1.2)); // moving on with them still inside: a second
        step(&mut w, true, None); // they left
        step(&mut w, true, Some(1.8)); // a new visit, still open at the end
        let m = w.motions();
        assert_eq!(m.len(), 3, "{m:?}");
        assert!((m[0].start_s - 0.05).abs() < 1e-12 && (m[0].end_s - 0.2).abs() < 1e-12);
        assert!((m[0].commanded_s - 0.1).abs() < 1e-12);
        assert_eq!(m[0].nearest_m, 1.4);
        assert_eq!((m[1].nearest_m, m[2].nearest_m), (1.2, 1.8));
        let s = NearMotionSummary::of(&m, 0.06);
        assert!((s.seconds - 0.2).abs() < 1e-12);
        assert_eq!(s.late, vec![m[0]]);
        assert_eq!(s.nearest_m, Some(1.2));
        assert_eq!(s.nearest_late_m(), Some(1.4));
        assert_eq!(
            NearMotionSummary::of(&[], 0.5),
            NearMotionSummary::default()
        );
    }
}
