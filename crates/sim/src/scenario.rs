//! Scenario files: the warehouse described in TOML (see
//! `scenarios/default.toml`, which is also the built-in default).
//!
//! Parse errors come from the TOML reader with their line and column;
//! semantic errors (a container on a location the rack does not have, a
//! marker ID used twice, …) name the line of the table they are in.

use serde::Deserialize;
use std::ops::Range;
use toml::Spanned;

/// The default scenario file, as shipped.
pub const DEFAULT_SCENARIO: &str = include_str!("../scenarios/default.toml");

/// A scenario that cannot be used, with the line it is on (1-based, when known).
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError {
    /// Line of the offending table or value, if known.
    pub line: Option<usize>,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.line {
            Some(l) => write!(f, "line {l}: {}", self.message),
            None => write!(f, "{}", self.message),
        }
    }
}

impl std::error::Error for ScenarioError {}

/// A scenario file that cannot be loaded: unreadable, or not a valid scenario.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioFileError {
    /// The file could not be read.
    #[error("{}: {source}", .path.display())]
    Read {
        /// The file.
        path: std::path::PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// The file is not a valid scenario (the error names the line).
    #[error("{}: {source}", .path.display())]
    Invalid {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong, and where.
        source: ScenarioError,
    },
}

/// The whole warehouse.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Free-text name.
    pub name: String,
    /// Marker dictionary name (`aruco_4x4_50`, `apriltag_36h11`, …).
    pub dictionary: Spanned<String>,
    /// The floor.
    pub floor: Floor,
    /// Corridors.
    #[serde(default)]
    pub aisles: Vec<Aisle>,
    /// The robot's identity and start.
    pub robot: RobotSpec,
    /// Storage racks.
    pub racks: Vec<Spanned<RackSpec>>,
    /// The kitting trolley.
    pub trolley: Spanned<TrolleySpec>,
    /// Static obstacles.
    #[serde(default)]
    pub obstacles: Vec<Spanned<ObstacleSpec>>,
    /// People walking about.
    #[serde(default)]
    pub people: Vec<Spanned<PersonSpec>>,
    /// What varies with the seed.
    #[serde(default)]
    pub randomize: Randomize,
}

/// The floor: a rectangle from the origin.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Floor {
    /// Extent along world x and y, metres.
    pub size: [f64; 2],
}

/// A corridor between two points.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Aisle {
    /// Its name.
    pub name: String,
    /// Start of the centre line (x, y), metres.
    pub from: [f64; 2],
    /// End of the centre line (x, y), metres.
    pub to: [f64; 2],
    /// Width, metres.
    pub width: f64,
}

/// The robot.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Robot ID written to the journal.
    pub id: String,
    /// Start pose: x, y (metres), yaw (degrees).
    pub start: [f64; 3],
}

/// A storage rack.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RackSpec {
    /// Rack ID (as on its label).
    pub id: String,
    /// ID of its rack marker.
    pub marker_id: u32,
    /// Side of the rack marker's black square, metres.
    #[serde(default = "default_rack_marker")]
    pub marker_size: f64,
    /// Floor point at the middle of the rack front (x, y), metres.
    pub position: [f64; 2],
    /// Heading, degrees (0: the front faces world -y).
    #[serde(default)]
    pub yaw_deg: f64,
    /// Board top heights, bottom to top, metres; rows stand on all but the last.
    pub board_heights: Vec<f64>,
    /// Shelf locations per row.
    pub columns: usize,
    /// Width of one location, metres.
    pub location_width: f64,
    /// Depth of the boards, metres.
    #[serde(default = "default_depth")]
    pub depth: f64,
    /// Side of the location markers' black square, metres.
    #[serde(default = "default_location_marker")]
    pub location_marker_size: f64,
    /// Marker ID of row 1, column 1; the others follow row by row.
    pub first_location_marker_id: u32,
    /// Containers on the rack.
    #[serde(default)]
    pub containers: Vec<Spanned<ContainerSpec>>,
}

fn default_rack_marker() -> f64 {
    0.15
}
fn default_location_marker() -> f64 {
    0.05
}
fn default_depth() -> f64 {
    0.45
}

/// A container on a shelf location.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContainerSpec {
    /// Shelf row, 1-based from the bottom.
    pub row: usize,
    /// Column, 1-based from the left as seen from the front.
    pub column: usize,
    /// Label printed on it (the order names it).
    pub label: String,
    /// Width, depth, height, metres.
    pub size: [f64; 3],
}

/// The kitting trolley.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrolleySpec {
    /// Trolley ID.
    pub id: String,
    /// ID of its marker.
    pub marker_id: u32,
    /// Side of its marker's black square, metres.
    #[serde(default = "default_rack_marker")]
    pub marker_size: f64,
    /// Floor point at the middle of its front (x, y), metres.
    pub position: [f64; 2],
    /// Heading, degrees.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Height of the top surface, metres.
    pub top_height: f64,
    /// Width and depth of the top, metres.
    pub size: [f64; 2],
    /// Slot rows (front to back).
    pub rows: usize,
    /// Slot columns.
    pub columns: usize,
    /// Slot centre spacing across and along (x, y), metres.
    pub slot_pitch: [f64; 2],
    /// Centre of the reject slot on the top (x, y in the trolley frame,
    /// y from the front), metres: where a container that failed its line
    /// goes when it cannot be put back on its shelf. None: no reject slot.
    #[serde(default)]
    pub reject_slot: Option<[f64; 2]>,
}

/// A static obstacle (a box on the floor).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Centre on the floor (x, y), metres.
    pub position: [f64; 2],
    /// Size x, y, z, metres.
    pub size: [f64; 3],
    /// Heading, degrees.
    #[serde(default)]
    pub yaw_deg: f64,
}

/// A person walking a path back and forth.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersonSpec {
    /// Way points (x, y), metres; at least two.
    pub path: Vec<[f64; 2]>,
    /// Walking speed, m/s.
    #[serde(default = "default_speed")]
    pub speed: f64,
    /// Time the walk starts (before it the person is not in the warehouse), seconds.
    #[serde(default)]
    pub start_s: f64,
    /// Time the person leaves the warehouse, seconds (never when absent).
    #[serde(default)]
    pub end_s: Option<f64>,
    /// Crouching (1.2 m tall, e.g. at a low shelf) rather than standing.
    #[serde(default)]
    pub crouching: bool,
}

fn default_speed() -> f64 {
    1.2
}

/// Seeded variation.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Randomize {
    /// Container offset from the location centre (±), metres.
    #[serde(default = "d_offset")]
    pub container_offset: f64,
    /// Container yaw (±), degrees.
    #[serde(default = "d_yaw")]
    pub container_yaw_deg: f64,
    /// Container front deeper or shallower (±), metres.
    #[serde(default = "d_depth")]
    pub container_depth_offset: f64,
    /// Lighting gain range.
    #[serde(default = "d_gain")]
    pub lighting_gain: [f64; 2],
    /// Marker ink wear range.
    #[serde(default = "d_wear")]
    pub marker_wear: [f64; 2],
    /// `nominal` (the study's mock-up) or `hard` (what physical shelves add,
    /// as set in [`HardWorld`]).
    #[serde(default)]
    pub tier: Tier,
    /// The hard tier's settings (used when `tier = "hard"`).
    #[serde(default)]
    pub hard: HardWorld,
}

/// Which world a scenario's seeds draw from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Tier {
    /// The study's mock set-up: containers well apart, fresh markers, even light.
    #[default]
    Nominal,
    /// What physical shelves do to the method ([`HardWorld`]).
    Hard,
}

impl Tier {
    /// Its name in scenario files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Tier::Nominal => "nominal",
            Tier::Hard => "hard",
        }
    }
}

/// What the hard tier adds to a world. Each effect is switched off by
/// `false` or 0 (`[randomize.hard]` in a scenario file); the defaults are
/// chosen from what real shelves look like, the reason beside each (see
/// also docs/hard-world.md).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HardWorld {
    /// Narrowest gap between neighbouring containers, metres. 1 cm: bins
    /// on a full shelf are pushed together by hand until they nearly touch.
    pub min_gap: f64,
    /// Containers fill their location: widths are drawn up to the location
    /// width less `min_gap`, heights from 12 cm up to the clearance, so a
    /// shelf holds different sizes side by side.
    pub fill_locations: bool,
    /// How much further forward (or back) than nominal a container's front
    /// may stand, metres. 5 cm: bins are pushed in to different depths.
    pub front_spread: f64,
    /// Container yaw (±), degrees. 10°: the most a bin pushed in by one
    /// corner turns before it meets its neighbour (also limited so it does not).
    pub container_yaw_deg: f64,
    /// Share of containers that are dark (black HDPE totes, NIR albedo
    /// 5–12 %: the ToF camera loses many of their pixels).
    pub dark_share: f64,
    /// Share of containers that are glossy: near the concave corners a
    /// glossy front returns light by a second bounce (multipath), so depth
    /// there reads long, by up to `multipath_bias` metres; at normal
    /// incidence its specular highlight saturates the pixels.
    pub glossy_share: f64,
    /// Largest multipath bias at a glossy front's corners, metres (1.5 cm,
    /// the size reported for ToF cameras in concave corners).
    pub multipath_bias: f64,
    /// Share of containers with a paper label on the front (a 2 mm patch
    /// standing proud of the front, 6–10 cm wide).
    pub label_share: f64,
    /// Share of containers with a strap (tamper seal, 2 cm wide, 3 mm thick)
    /// running down the front and over the lip.
    pub strap_share: f64,
    /// Share of containers with transparent wrap over the front: depth
    /// through it is noisy (σ 4 mm) and biased towards the camera (3 mm).
    pub wrap_share: f64,
    /// The arm's gripper and a held container collide with shelves and
    /// neighbours (approach, grasp, lift and retract are checked): the hand
    /// stops and the robot reports an arm fault (see `crate::arm`).
    pub arm_collisions: bool,
    /// The gripper (jaws and housing, not the arm's links) is in the scene:
    /// the hand camera sees the closed jaws' tips at the bottom of its image,
    /// the body cameras the gripper when it reaches out low in front.
    pub self_occlusion: bool,
    /// Lighting gain range: from dim aisles (0.3) to harsh light under a
    /// skylight (1.8).
    pub lighting_gain: [f64; 2],
    /// Share of markers crossed by a cast shadow edge (a post, a person or
    /// the arm between the lamp and the marker). Indoors the ambient and
    /// fill light keep the shadowed side at 40–75 % of the lit side.
    pub shadow_share: f64,
    /// Marker ink wear range: worn labels lose up to half their contrast
    /// (wear 0.3 lightens black to albedo 0.28 against white 0.85: a
    /// Michelson contrast of 0.5 instead of 0.9).
    pub marker_wear: [f64; 2],
    /// Share of markers partly covered (a piece of tape or a price label
    /// over one corner region, up to 15 % of the square).
    pub marker_cover_share: f64,
    /// Marker tilt (±), degrees: shelf front lips bent by trolleys and
    /// forklifts, up to 12° about the horizontal, half that about vertical.
    pub marker_tilt_deg: f64,
    /// People stand next to the racks, walk between the robot and the rack,
    /// and crouch in front of low shelves (in the evaluation's kits).
    pub people_near_racks: bool,
}

impl Default for HardWorld {
    fn default() -> Self {
        Self {
            min_gap: 0.01,
            fill_locations: true,
            front_spread: 0.05,
            container_yaw_deg: 10.0,
            dark_share: 0.2,
            glossy_share: 0.2,
            multipath_bias: 0.015,
            label_share: 0.5,
            strap_share: 0.15,
            wrap_share: 0.15,
            arm_collisions: true,
            self_occlusion: true,
            lighting_gain: [0.3, 1.8],
            shadow_share: 0.4,
            marker_wear: [0.0, 0.3],
            marker_cover_share: 0.1,
            marker_tilt_deg: 12.0,
            people_near_racks: true,
        }
    }
}

fn d_offset() -> f64 {
    0.02
}
fn d_yaw() -> f64 {
    4.0
}
fn d_depth() -> f64 {
    0.03
}
fn d_gain() -> [f64; 2] {
    [0.75, 1.25]
}
fn d_wear() -> [f64; 2] {
    [0.0, 0.15]
}

impl Default for Randomize {
    fn default() -> Self {
        Self {
            container_offset: d_offset(),
            container_yaw_deg: d_yaw(),
            container_depth_offset: d_depth(),
            lighting_gain: d_gain(),
            marker_wear: d_wear(),
            tier: Tier::Nominal,
            hard: HardWorld::default(),
        }
    }
}

fn line_of(text: &str, span: Range<usize>) -> usize {
    text[..span.start.min(text.len())].matches('\n').count() + 1
}

impl Scenario {
    /// The built-in default scenario.
    pub fn default_scenario() -> Self {
        Self::parse(DEFAULT_SCENARIO).expect("the shipped default scenario is valid")
    }

    /// Reads and validates a scenario file, or gives the built-in default
    /// when `path` is None; errors name the file and line.
    pub fn load(path: Option<&std::path::Path>) -> Result<Self, ScenarioFileError> {
        let Some(p) = path else {
            return Ok(Self::default_scenario());
        };
        let text = std::fs::read_to_string(p).map_err(|source| ScenarioFileError::Read {
            path: p.to_path_buf(),
            source,
        })?;
        Self::parse(&text).map_err(|source| ScenarioFileError::Invalid {
            path: p.to_path_buf(),
            source,
        })
    }

    /// Parses and validates a scenario file's text.
    pub fn parse(text: &str) -> Result<Self, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| {
            let line = e.span().map(|sp| line_of(text, sp));
            ScenarioError {
                line,
                message: e.message().trim().to_string(),
            }
        })?;
        s.validate(text)?;
        Ok(s)
    }

    fn validate(&self, text: &str) -> Result<(), ScenarioError> {
        let err = |span: Range<usize>, message: String| ScenarioError {
            line: Some(line_of(text, span)),
            message,
        };
        let dict =
            kitpick_markers::Dictionary::by_name(self.dictionary.get_ref()).ok_or_else(|| {
                err(
                    self.dictionary.span(),
                    format!("unknown marker dictionary {:?}", self.dictionary.get_ref()),
                )
            })?;
        let n_ids = dict.codes.len() as u32;
        let [fx, fy] = self.floor.size;
        if !(fx > 1.0 && fy > 1.0 && fx < 1000.0 && fy < 1000.0) {
            return Err(ScenarioError {
                line: None,
                message: format!("floor size {fx} x {fy} m is not between 1 and 1000 m"),
            });
        }
        let on_floor = |p: [f64; 2]| p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= fx && p[1] <= fy;
        let mut used: std::collections::BTreeMap<u32, String> = Default::default();
        let mut use_id = |id: u32, what: String, span: Range<usize>| -> Result<(), ScenarioError> {
            if id >= n_ids {
                return Err(err(
                    span,
                    format!(
                        "{what}: marker ID {id} is not in {} (IDs 0..{})",
                        self.dictionary.get_ref(),
                        n_ids - 1
                    ),
                ));
            }
            if let Some(prev) = used.insert(id, what.clone()) {
                return Err(err(
                    span,
                    format!("{what}: marker ID {id} is already used by {prev}"),
                ));
            }
            Ok(())
        };
        if self.racks.is_empty() {
            return Err(ScenarioError {
                line: None,
                message: "the scenario has no racks".into(),
            });
        }
        let mut rack_ids = std::collections::BTreeSet::new();
        for r in &self.racks {
            let sp = r.span();
            let r = r.get_ref();
            if !rack_ids.insert(r.id.clone()) {
                return Err(err(sp, format!("rack {:?} is defined twice", r.id)));
            }
            if !on_floor(r.position) {
                return Err(err(sp, format!("rack {:?} stands outside the floor", r.id)));
            }
            if r.board_heights.len() < 2 {
                return Err(err(
                    sp,
                    format!("rack {:?}: board_heights needs at least two boards", r.id),
                ));
            }
            if r.board_heights[0] < 0.3 {
                return Err(err(sp, format!("rack {:?}: the first board must be at least 0.3 m high (the rack marker sits below it)", r.id)));
            }
            if r.board_heights.windows(2).any(|w| w[1] - w[0] < 0.15) {
                return Err(err(
                    sp,
                    format!(
                        "rack {:?}: board heights must rise by at least 0.15 m",
                        r.id
                    ),
                ));
            }
            if r.columns == 0 || r.columns > 100 {
                return Err(err(sp, format!("rack {:?}: columns must be 1..100", r.id)));
            }
            if !(0.1..=2.0).contains(&r.location_width) || !(0.2..=1.5).contains(&r.depth) {
                return Err(err(
                    sp,
                    format!(
                        "rack {:?}: location_width must be 0.1..2 m and depth 0.2..1.5 m",
                        r.id
                    ),
                ));
            }
            if !(0.02..=0.3).contains(&r.marker_size)
                || !(0.02..=0.1).contains(&r.location_marker_size)
            {
                return Err(err(
                    sp,
                    format!("rack {:?}: marker sizes out of range", r.id),
                ));
            }
            use_id(r.marker_id, format!("rack {}", r.id), sp.clone())?;
            let rows = r.board_heights.len() - 1;
            for i in 0..rows * r.columns {
                use_id(
                    r.first_location_marker_id + i as u32,
                    format!(
                        "rack {} location {}/{}",
                        r.id,
                        i / r.columns + 1,
                        i % r.columns + 1
                    ),
                    sp.clone(),
                )?;
            }
            let mut taken = std::collections::BTreeSet::new();
            for c in &r.containers {
                let csp = c.span();
                let c = c.get_ref();
                if c.row == 0 || c.row > rows || c.column == 0 || c.column > r.columns {
                    return Err(err(csp, format!("container {:?}: rack {} has rows 1..{} and columns 1..{}, not row {} column {}", c.label, r.id, rows, r.columns, c.row, c.column)));
                }
                if !taken.insert((c.row, c.column)) {
                    return Err(err(
                        csp,
                        format!(
                            "container {:?}: rack {} row {} column {} already holds a container",
                            c.label, r.id, c.row, c.column
                        ),
                    ));
                }
                let [w, d, h] = c.size;
                let clearance = r.board_heights[c.row] - r.board_heights[c.row - 1] - 0.025;
                if !(w > 0.05 && d > 0.05 && h > 0.05) {
                    return Err(err(
                        csp,
                        format!(
                            "container {:?}: size must be positive and at least 5 cm",
                            c.label
                        ),
                    ));
                }
                if w > r.location_width - 0.02 {
                    return Err(err(
                        csp,
                        format!(
                            "container {:?}: {w} m wide does not fit a {} m location",
                            c.label, r.location_width
                        ),
                    ));
                }
                if d > r.depth {
                    return Err(err(
                        csp,
                        format!(
                            "container {:?}: {d} m deep does not fit the {} m board",
                            c.label, r.depth
                        ),
                    ));
                }
                if h > clearance - 0.05 {
                    return Err(err(csp, format!("container {:?}: {h} m high leaves less than 5 cm below the board above ({clearance:.2} m clear)", c.label)));
                }
            }
        }
        let t = self.trolley.get_ref();
        let tsp = self.trolley.span();
        if !on_floor(t.position) {
            return Err(err(tsp, "the trolley stands outside the floor".into()));
        }
        if !(0.3..=1.2).contains(&t.top_height) {
            return Err(err(tsp, "trolley top_height must be 0.3..1.2 m".into()));
        }
        if t.rows == 0 || t.columns == 0 {
            return Err(err(
                tsp,
                "the trolley needs at least one slot row and column".into(),
            ));
        }
        if t.columns as f64 * t.slot_pitch[0] > t.size[0] + 1e-9
            || t.rows as f64 * t.slot_pitch[1] > t.size[1] + 1e-9
        {
            return Err(err(
                tsp,
                format!(
                    "the trolley's {} x {} slots at {:?} m pitch do not fit its {:?} m top",
                    t.rows, t.columns, t.slot_pitch, t.size
                ),
            ));
        }
        if let Some([x, y]) = t.reject_slot {
            // Off the slot grid by at least half a pitch, so a rejected
            // container stands clear of the kit's containers.
            let grid_x = t.columns as f64 * t.slot_pitch[0] / 2.0;
            let grid_y = t.rows as f64 * t.slot_pitch[1] / 2.0;
            let off_x = x.abs() - grid_x >= t.slot_pitch[0] / 2.0 - 1e-9;
            let off_y = (y - t.size[1] / 2.0).abs() - grid_y >= t.slot_pitch[1] / 2.0 - 1e-9;
            if x.abs() > t.size[0] / 2.0 || !(0.0..=t.size[1]).contains(&y) || !(off_x || off_y) {
                return Err(err(
                    tsp,
                    format!(
                        "the trolley's reject slot at [{x}, {y}] m must be on its {:?} m top and half a slot pitch clear of the slot grid",
                        t.size
                    ),
                ));
            }
        }
        use_id(t.marker_id, format!("trolley {}", t.id), tsp)?;
        for o in &self.obstacles {
            if !on_floor(o.get_ref().position) || o.get_ref().size.iter().any(|&s| s <= 0.0) {
                return Err(err(
                    o.span(),
                    "obstacle outside the floor or with a non-positive size".into(),
                ));
            }
        }
        for p in &self.people {
            let ps = p.get_ref();
            if ps.path.len() < 2 {
                return Err(err(
                    p.span(),
                    "a person's path needs at least two points".into(),
                ));
            }
            if !(ps.speed > 0.0 && ps.speed < 3.0) {
                return Err(err(
                    p.span(),
                    format!("walking speed {} m/s is not in (0, 3)", ps.speed),
                ));
            }
            if ps.path.iter().any(|&q| !on_floor(q)) {
                return Err(err(p.span(), "a person's path leaves the floor".into()));
            }
        }
        let rz = &self.randomize;
        if rz.container_offset < 0.0
            || rz.container_yaw_deg < 0.0
            || rz.container_depth_offset < 0.0
            || rz.lighting_gain[0] <= 0.0
            || rz.lighting_gain[1] < rz.lighting_gain[0]
            || rz.marker_wear[0] < 0.0
            || rz.marker_wear[1] >= 0.9
            || rz.marker_wear[1] < rz.marker_wear[0]
        {
            return Err(ScenarioError {
                line: None,
                message: "[randomize]: ranges must be non-negative, lighting gain positive, marker wear below 0.9".into(),
            });
        }
        let h = &rz.hard;
        let share = |x: f64| (0.0..=1.0).contains(&x);
        if !(h.min_gap >= 0.0
            && h.front_spread >= 0.0
            && (0.0..=30.0).contains(&h.container_yaw_deg)
            && (0.0..=0.05).contains(&h.multipath_bias)
            && [
                h.dark_share,
                h.glossy_share,
                h.label_share,
                h.strap_share,
                h.wrap_share,
                h.shadow_share,
                h.marker_cover_share,
            ]
            .into_iter()
            .all(share)
            && h.lighting_gain[0] > 0.0
            && h.lighting_gain[1] >= h.lighting_gain[0]
            && h.marker_wear[0] >= 0.0
            && h.marker_wear[1] < 0.9
            && h.marker_wear[1] >= h.marker_wear[0]
            && (0.0..=30.0).contains(&h.marker_tilt_deg))
        {
            return Err(ScenarioError {
                line: None,
                message: "[randomize.hard]: shares must be in [0, 1], lengths non-negative, angles at most 30°, lighting gain positive, marker wear below 0.9".into(),
            });
        }
        Ok(())
    }
}

/// Text of a large warehouse scenario: `racks` racks of `rows` × `columns`
/// locations in rows of five along aisles, every location with a container
/// (for scaling benchmarks and fleet-size evaluations). Uses `aruco_6x6_1000`
/// for enough marker IDs.
pub fn large_warehouse_toml(racks: usize, rows: usize, columns: usize) -> String {
    use std::fmt::Write;
    let lw = 0.36;
    let rack_w = columns as f64 * lw + 0.1;
    let per_line = 5usize;
    let lines = racks.div_ceil(per_line);
    let fx = per_line as f64 * (rack_w + 1.0) + 2.0;
    let fy = lines as f64 * 3.2 + 4.0;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "name = \"large warehouse {racks} racks x {} locations\"\ndictionary = \"aruco_6x6_1000\"",
        rows * columns
    );
    let _ = writeln!(
        s,
        "[floor]\nsize = [{fx:.2}, {fy:.2}]\n[robot]\nid = \"spot-01\"\nstart = [1.0, 1.0, 90.0]"
    );
    let boards: Vec<String> = (0..=rows)
        .map(|r| format!("{:.2}", 0.4 + 0.4 * r as f64))
        .collect();
    let mut next_id = 0u32;
    for k in 0..racks {
        let (i, j) = (k % per_line, k / per_line);
        let x = 1.0 + rack_w / 2.0 + i as f64 * (rack_w + 1.0);
        let y = 3.0 + j as f64 * 3.2;
        let _ = writeln!(s, "[[racks]]\nid = \"R{}\"\nmarker_id = {next_id}\nposition = [{x:.3}, {y:.3}]\nboard_heights = [{}]\ncolumns = {columns}\nlocation_width = {lw}\nfirst_location_marker_id = {}", k + 1, boards.join(", "), next_id + 1);
        next_id += 1 + (rows * columns) as u32;
        for r in 1..=rows {
            for c in 1..=columns {
                let _ = writeln!(s, "[[racks.containers]]\nrow = {r}\ncolumn = {c}\nlabel = \"C-{}-{r}-{c}\"\nsize = [0.24, 0.30, 0.20]", k + 1);
            }
        }
    }
    let _ = writeln!(s, "[trolley]\nid = \"T1\"\nmarker_id = {next_id}\nposition = [1.5, 1.0]\ntop_height = 0.55\nsize = [0.9, 0.6]\nrows = 2\ncolumns = 3\nslot_pitch = [0.28, 0.30]");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_warehouse_is_valid() {
        let s = Scenario::parse(&large_warehouse_toml(20, 3, 10)).unwrap();
        assert_eq!(s.racks.len(), 20);
        assert_eq!(
            s.racks
                .iter()
                .map(|r| r.get_ref().containers.len())
                .sum::<usize>(),
            600
        );
    }

    #[test]
    fn default_parses() {
        let s = Scenario::default_scenario();
        assert_eq!(s.racks.len(), 1);
        assert_eq!(s.racks[0].get_ref().containers.len(), 6);
    }

    #[test]
    fn errors_name_the_line() {
        let bad = DEFAULT_SCENARIO.replace(
            "columns = 3\nlocation_width",
            "columns = \"three\"\nlocation_width",
        );
        let e = Scenario::parse(&bad).unwrap_err();
        let line = DEFAULT_SCENARIO
            .lines()
            .position(|l| l.starts_with("columns = 3"))
            .unwrap()
            + 1;
        assert_eq!(e.line, Some(line), "{e}");

        let bad = DEFAULT_SCENARIO.replace("row = 2\ncolumn = 3", "row = 3\ncolumn = 3");
        let e = Scenario::parse(&bad).unwrap_err();
        assert!(e.to_string().contains("row 3 column 3"), "{e}");
        assert!(e.line.unwrap() > 60, "{e}");

        let bad = DEFAULT_SCENARIO.replace("marker_id = 10", "marker_id = 3");
        let e = Scenario::parse(&bad).unwrap_err();
        assert!(e.to_string().contains("already used"), "{e}");

        let bad = DEFAULT_SCENARIO.replace("dictionary = \"aruco_4x4_50\"", "dictionary = \"qr\"");
        assert!(Scenario::parse(&bad)
            .unwrap_err()
            .to_string()
            .contains("line 16"));
        assert!(Scenario::parse("name = 1").is_err());
    }
}
