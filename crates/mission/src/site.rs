//! The site map: what the robot knows about the warehouse before it moves —
//! where racks and the trolley stand (roughly: the markers refine it), their
//! marker IDs, the shelf layout, which container is registered at which
//! location, and the static obstacles. World frame = odometry frame at start.

use serde::{Deserialize, Serialize};

/// A floor rectangle the base must keep clear of (the one the simulator and
/// the safety layer use too).
pub use kitpick_geometry::Footprint;

/// A registered container.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SiteContainer {
    /// Label.
    pub label: String,
    /// Rack ID.
    pub rack: String,
    /// Row, 1-based from the bottom.
    pub row: usize,
    /// Column, 1-based from the left.
    pub column: usize,
    /// Width, depth, height, metres.
    pub size: [f64; 3],
}

/// A rack.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SiteRack {
    /// Rack ID.
    pub id: String,
    /// Rack marker ID.
    pub marker_id: u32,
    /// Rack marker side, metres.
    pub marker_size: f64,
    /// Rack frame on the floor: x, y, yaw (front faces the rack's −y).
    pub pose: [f64; 3],
    /// Board top heights, metres.
    pub board_heights: Vec<f64>,
    /// Locations per row.
    pub columns: usize,
    /// Location width, metres.
    pub location_width: f64,
    /// Location marker side, metres.
    pub location_marker_size: f64,
    /// Marker ID of row 1, column 1 (then row by row).
    pub first_location_marker_id: u32,
}

impl SiteRack {
    /// Rows of locations.
    pub fn rows(&self) -> usize {
        self.board_heights.len().saturating_sub(1)
    }

    /// Marker ID of a location.
    pub fn location_marker(&self, row: usize, column: usize) -> u32 {
        self.first_location_marker_id + ((row - 1) * self.columns + column - 1) as u32
    }
}

/// The trolley.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SiteTrolley {
    /// Trolley ID.
    pub id: String,
    /// Marker ID.
    pub marker_id: u32,
    /// Marker side, metres.
    pub marker_size: f64,
    /// Trolley frame on the floor: x, y, yaw.
    pub pose: [f64; 3],
    /// Top surface height, metres.
    pub top_height: f64,
    /// Slot rows (front to back).
    pub rows: usize,
    /// Slot columns.
    pub columns: usize,
    /// Slot centres in the trolley frame (x, y), row by row.
    pub slots: Vec<[f64; 2]>,
    /// The reject slot's centre in the trolley frame (x, y): where a
    /// container goes that failed its line and could not be put back on
    /// its shelf (None: the trolley has none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reject_slot: Option<[f64; 2]>,
    /// Its top, width × depth, metres: lets the trolley be found from depth
    /// when its marker cannot be read (None: only from its marker).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub size: Option<[f64; 2]>,
}

/// The site.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SiteMap {
    /// Marker dictionary name.
    pub dictionary: String,
    /// Floor extent (x, y), metres.
    pub floor: [f64; 2],
    /// Racks.
    pub racks: Vec<SiteRack>,
    /// The trolley.
    pub trolley: SiteTrolley,
    /// Registered containers.
    pub containers: Vec<SiteContainer>,
    /// Static obstacles (racks, trolley, walls, others).
    pub footprints: Vec<Footprint>,
}

impl SiteMap {
    /// The rack with this ID.
    pub fn rack(&self, id: &str) -> Option<&SiteRack> {
        self.racks.iter().find(|r| r.id == id)
    }

    /// The container registered at a location.
    pub fn container_at(&self, rack: &str, row: usize, column: usize) -> Option<&SiteContainer> {
        self.containers
            .iter()
            .find(|c| c.rack == rack && c.row == row && c.column == column)
    }
}
