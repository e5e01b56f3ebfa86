//! A person the body cameras lose sight of while coming closer is held for
//! a moment where they would be by now. Spot's five body cameras leave gaps
//! near the body's corners: someone walking into the rear corner from the
//! side is seen at 2 m by one camera, in none at the next check and by the
//! next camera at 1.4 m a check later. Between those checks the robot would
//! otherwise drive on.

use kitpick_robot::CameraId;

/// Fastest closing speed taken from two sightings, m/s: a brisk walk and
/// the robot's own speed; more is depth noise or two different people.
const MAX_CLOSING: f64 = 2.5;

/// A sighting this much farther than where the held person would be by now
/// is someone else, metres.
const OTHER_PERSON: f64 = 0.5;

/// The nearest person of the last checks.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    /// When they were last seen, seconds.
    time: f64,
    /// How far they were then, metres.
    distance: f64,
    /// Which camera saw them.
    camera: CameraId,
    /// How fast they were coming closer, m/s (0: not coming closer).
    closing: f64,
}

impl Track {
    fn distance_at(&self, now: f64) -> f64 {
        (self.distance - self.closing * (now - self.time)).max(0.0)
    }
}

/// Where a lost person is held to be.
#[derive(Debug, Clone, PartialEq)]
pub struct HeldPerson {
    /// Where they would be by now at the speed they were coming closer, metres.
    pub distance: f64,
    /// The camera that saw them last.
    pub camera: CameraId,
    /// Where they were last seen, metres.
    pub last_seen: f64,
    /// How fast they were coming closer, m/s.
    pub closing: f64,
}

/// Follows the nearest person from check to check (see the module).
#[derive(Debug, Clone, Default)]
pub struct LostPersonHold {
    track: Option<Track>,
}

impl LostPersonHold {
    /// One check at `now`: the nearest person it saw, if any (distance and
    /// camera). Returns the person to hold, when the nearest person of the
    /// last checks was coming closer, was seen at most `hold_s` seconds ago
    /// (0: never held) and this check did not see them.
    pub fn update(
        &mut self,
        now: f64,
        seen: Option<(f64, CameraId)>,
        hold_s: f64,
    ) -> Option<HeldPerson> {
        let live = self
            .track
            .filter(|t| hold_s > 0.0 && now - t.time <= hold_s + 1e-9);
        let held = |t: Track| HeldPerson {
            distance: t.distance_at(now),
            camera: t.camera,
            last_seen: t.distance,
            closing: t.closing,
        };
        match (seen, live) {
            // Someone else, farther than the held person would be: hold them.
            (Some((d, _)), Some(t)) if t.closing > 0.0 && d > t.distance_at(now) + OTHER_PERSON => {
                Some(held(t))
            }
            (Some((d, camera)), live) => {
                let closing = live.map_or(0.0, |t| {
                    let dt = now - t.time;
                    if dt > 1e-9 {
                        ((t.distance - d) / dt).clamp(0.0, MAX_CLOSING)
                    } else {
                        0.0
                    }
                });
                self.track = Some(Track {
                    time: now,
                    distance: d,
                    camera,
                    closing,
                });
                None
            }
            (None, Some(t)) if t.closing > 0.0 => Some(held(t)),
            (None, _) => {
                self.track = None;
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_person_coming_closer_is_held_where_they_would_be_until_the_hold_ends() {
        let mut h = LostPersonHold::default();
        assert_eq!(h.update(0.0, Some((2.6, CameraId::Right)), 1.0), None);
        assert_eq!(h.update(0.3, Some((2.3, CameraId::Right)), 1.0), None);
        // Lost at the next check: 1 m/s closer, so 0.3 m nearer by now.
        let p = h.update(0.6, None, 1.0).unwrap();
        assert!(
            (p.distance - 2.0).abs() < 1e-9 && p.camera == CameraId::Right,
            "{p:?}"
        );
        assert!((p.closing - 1.0).abs() < 1e-9 && (p.last_seen - 2.3).abs() < 1e-9);
        // Someone else far away does not end the hold.
        let p = h.update(0.9, Some((4.0, CameraId::Left)), 1.0).unwrap();
        assert!((p.distance - 1.7).abs() < 1e-9, "{p:?}");
        // Seen again, by another camera: followed from there.
        assert_eq!(h.update(1.2, Some((1.4, CameraId::Back)), 1.0), None);
        // A hold ends a second after the last sighting.
        assert!(h.update(2.2, None, 1.0).is_some());
        assert_eq!(h.update(2.3, None, 1.0), None);
        assert_eq!(h.update(2.4, None, 1.0), None);
    }

    #[test]
    fn a_person_standing_or_walking_away_is_not_held() {
        let mut h = LostPersonHold::default();
        h.update(0.0, Some((1.5, CameraId::Back)), 1.0);
        h.update(0.3, Some((1.5, CameraId::Back)), 1.0);
        assert_eq!(h.update(0.6, None, 1.0), None);
        h.update(1.0, Some((1.5, CameraId::Back)), 1.0);
        h.update(1.3, Some((1.9, CameraId::Back)), 1.0);
        assert_eq!(h.update(1.6, None, 1.0), None);
        // A hold of 0 never holds.
        let mut h = LostPersonHold::default();
        h.update(0.0, Some((2.6, CameraId::Right)), 0.0);
        h.update(0.3, Some((2.3, CameraId::Right)), 0.0);
        assert_eq!(h.update(0.6, None, 0.0), None);
    }
}
