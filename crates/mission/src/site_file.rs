//! The site file: the [`SiteMap`] as TOML, for a robot that has no
//! simulated world behind it (`kitpick run --robot spot://… --site FILE`).
//! `kitpick sim scenario --site-of SCENARIO` writes the site a scenario
//! implies, so the simulator and a real warehouse use one format.
//!
//! Units as everywhere in kitpick: metres and radians; poses are floor
//! poses `[x, y, yaw]` in the site frame (the odometry frame where the robot
//! starts: x, y on the floor, yaw about z, counter-clockwise).

use std::collections::HashMap;

use crate::site::SiteMap;

/// Why a site file is not a site.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SiteError {
    /// Not TOML, or not the site's fields.
    #[error("line {line}: {message}")]
    Parse {
        /// Line (1-based).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// Well-formed, but not a site a robot can work in.
    #[error("{}{message}", line.map(|l| format!("line {l}: ")).unwrap_or_default())]
    Invalid {
        /// Line of the offending item, when found.
        line: Option<usize>,
        /// What is wrong.
        message: String,
    },
}

const HEADER: &str = "\
# kitpick site file: what the robot knows of the warehouse before it moves.
# Metres and radians; poses are [x, y, yaw] on the floor in the site frame
# (the odometry frame where the robot starts). Racks: marker, board heights
# (bottom to top), locations per row and their marker IDs (row 1 column 1
# first, then row by row); the trolley and its slot centres (row by row),
# with `reject_slot = [x, y]` where a container goes that failed its line and
# could not be put back on its shelf (leave it out: no reject slot) and
# `size = [width, depth]` of its top (leave it out: the trolley is found from
# its marker only, not also from depth when the marker cannot be read);
# the containers registered at each location; static floor obstacles.
";

impl SiteMap {
    /// The site as a documented TOML file.
    pub fn to_toml(&self) -> String {
        match toml::to_string(self) {
            Ok(body) => format!("{HEADER}\n{body}"),
            // Every field is a plain number, string or array: serialising cannot fail.
            Err(e) => format!("{HEADER}\n# not serialisable: {e}\n"),
        }
    }

    /// Parses and validates a site file; errors name the line.
    pub fn from_toml(text: &str) -> Result<SiteMap, SiteError> {
        let site: SiteMap = toml::from_str(text).map_err(|e| SiteError::Parse {
            line: e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
                .unwrap_or(1),
            message: e.message().to_string(),
        })?;
        site.validate(text)?;
        Ok(site)
    }

    fn validate(&self, text: &str) -> Result<(), SiteError> {
        let line_of = |needle: &str| text.lines().position(|l| l.contains(needle)).map(|i| i + 1);
        let bad = |line: Option<usize>, message: String| Err(SiteError::Invalid { line, message });
        if kitpick_markers::Dictionary::by_name(&self.dictionary).is_none() {
            return bad(
                line_of("dictionary"),
                format!("unknown marker dictionary '{}'", self.dictionary),
            );
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&self.floor) || self.floor.iter().any(|x| *x <= 0.0) {
            return bad(
                line_of("floor"),
                "floor must be two positive lengths".into(),
            );
        }
        if self.racks.is_empty() {
            return bad(None, "the site has no racks".into());
        }
        let mut markers: HashMap<u32, String> = HashMap::new();
        let mut claim = |id: u32, what: String, line: Option<usize>| -> Result<(), SiteError> {
            if let Some(other) = markers.insert(id, what.clone()) {
                return Err(SiteError::Invalid {
                    line,
                    message: format!("marker ID {id} of {what} is also the marker of {other}"),
                });
            }
            Ok(())
        };
        for (i, r) in self.racks.iter().enumerate() {
            let line = line_of(&format!("\"{}\"", r.id));
            if self.racks[..i].iter().any(|o| o.id == r.id) {
                return bad(line, format!("rack '{}' is listed twice", r.id));
            }
            if r.columns == 0 || r.rows() == 0 {
                return bad(
                    line,
                    format!(
                        "rack '{}' needs at least one column and two board heights",
                        r.id
                    ),
                );
            }
            if !finite(&r.pose)
                || !finite(&r.board_heights)
                || !r.board_heights.windows(2).all(|w| w[1] > w[0])
            {
                return bad(
                    line,
                    format!(
                        "rack '{}': board heights must rise from the bottom board up",
                        r.id
                    ),
                );
            }
            if !(r.marker_size > 0.0 && r.location_marker_size > 0.0 && r.location_width > 0.0) {
                return bad(
                    line,
                    format!(
                        "rack '{}': marker sizes and location width must be positive",
                        r.id
                    ),
                );
            }
            claim(r.marker_id, format!("rack '{}'", r.id), line)?;
            for row in 1..=r.rows() {
                for column in 1..=r.columns {
                    claim(
                        r.location_marker(row, column),
                        format!("rack '{}' row {row} column {column}", r.id),
                        line,
                    )?;
                }
            }
        }
        let t = &self.trolley;
        let tline = line_of("[trolley]");
        claim(t.marker_id, format!("trolley '{}'", t.id), tline)?;
        if t.rows == 0 || t.columns == 0 || t.slots.len() != t.rows * t.columns {
            return bad(
                tline,
                format!(
                    "trolley '{}': {} slot centres for {} rows × {} columns",
                    t.id,
                    t.slots.len(),
                    t.rows,
                    t.columns
                ),
            );
        }
        if !(t.marker_size > 0.0 && t.top_height > 0.0 && finite(&t.pose)) {
            return bad(
                tline,
                format!(
                    "trolley '{}': marker size and top height must be positive",
                    t.id
                ),
            );
        }
        if let Some(sz) = t.size {
            if !sz.iter().all(|v| v.is_finite() && *v > 0.0) {
                return bad(
                    tline,
                    format!("trolley '{}': size must be two positive numbers", t.id),
                );
            }
        }
        if let Some(r) = t.reject_slot {
            // A reject slot on a kit slot would put a failed container into the kit.
            let on_slot = t
                .slots
                .iter()
                .any(|s| (s[0] - r[0]).hypot(s[1] - r[1]) < 0.1);
            if !finite(&r) || on_slot {
                return bad(
                    line_of("reject_slot"),
                    format!(
                        "trolley '{}': the reject slot {r:?} must be a point clear of the slot centres",
                        t.id
                    ),
                );
            }
        }
        for (i, c) in self.containers.iter().enumerate() {
            let line = line_of(&format!("\"{}\"", c.label));
            let Some(r) = self.rack(&c.rack) else {
                return bad(
                    line,
                    format!(
                        "container '{}' stands on unknown rack '{}'",
                        c.label, c.rack
                    ),
                );
            };
            if c.row == 0 || c.row > r.rows() || c.column == 0 || c.column > r.columns {
                return bad(
                    line,
                    format!(
                        "container '{}': rack '{}' has no row {} column {}",
                        c.label, c.rack, c.row, c.column
                    ),
                );
            }
            if !c.size.iter().all(|s| s.is_finite() && *s > 0.0) {
                return bad(
                    line,
                    format!(
                        "container '{}': size must be three positive lengths",
                        c.label
                    ),
                );
            }
            if self.containers[..i].iter().any(|o| {
                o.label == c.label || (o.rack == c.rack && o.row == c.row && o.column == c.column)
            }) {
                return bad(
                    line,
                    format!("container '{}' or its location is listed twice", c.label),
                );
            }
        }
        for f in &self.footprints {
            if !finite(&f.center)
                || !f.yaw.is_finite()
                || !f.half.iter().all(|h| h.is_finite() && *h > 0.0)
            {
                return bad(
                    line_of(&format!("\"{}\"", f.what)),
                    format!("footprint '{}' needs positive half extents", f.what),
                );
            }
        }
        Ok(())
    }
}

#[cfg(all(test, feature = "sim"))]
mod tests {
    use super::*;

    fn default_site() -> SiteMap {
        let scenario = kitpick_sim::Scenario::default_scenario();
        crate::sim_site::site_from_world(&kitpick_sim::World::new(&scenario, 0))
    }

    #[test]
    fn a_site_survives_its_file() {
        let site = default_site();
        let text = site.to_toml();
        let back = SiteMap::from_toml(&text).unwrap();
        assert_eq!(back.to_toml(), text);
        assert_eq!(back.containers.len(), site.containers.len());
    }

    #[test]
    fn errors_name_the_line() {
        let text = default_site().to_toml();
        // Not TOML.
        let broken = text.replacen("columns = 3", "columns = ", 1);
        let e = SiteMap::from_toml(&broken).unwrap_err();
        let want = text
            .lines()
            .position(|l| l.starts_with("columns = 3"))
            .unwrap()
            + 1;
        assert!(
            matches!(e, SiteError::Parse { line, .. } if line == want),
            "{e}"
        );
        // A location marker that is also the trolley's.
        let clash = text.replacen("marker_id = 10", "marker_id = 3", 1);
        let e = SiteMap::from_toml(&clash).unwrap_err().to_string();
        assert!(e.starts_with("line ") && e.contains("marker ID 3"), "{e}");
        // A container on a location the rack does not have.
        let off = text.replacen("row = 1\ncolumn = 1", "row = 7\ncolumn = 1", 1);
        let e = SiteMap::from_toml(&off).unwrap_err().to_string();
        assert!(e.contains("has no row 7"), "{e}");
        // Slots that do not fill the grid.
        let rows = text.replacen("rows = 2", "rows = 3", 1);
        let e = SiteMap::from_toml(&rows).unwrap_err().to_string();
        assert!(e.contains("slot centres"), "{e}");
    }
}
