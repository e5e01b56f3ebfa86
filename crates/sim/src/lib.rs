//! kitpick's warehouse simulator, with exact ground truth for every test and
//! the evaluation:
//! - `scenario`: the warehouse as a TOML file (racks, containers, the
//!   trolley with its slots and reject slot, obstacles, people, what varies
//!   with the seed), validated with errors that name the line;
//! - `world`: the warehouse built from a scenario and a seed (racks with
//!   their markers, containers, the trolley, footprints, people walking);
//! - `robot`: the Spot-like robot (base with odometry noise, arm with its
//!   reach envelope, gripper with slips, the body and hand cameras);
//! - `arm`: the gripper as oriented boxes and the hard tier's arm collisions;
//! - `driver`: [`SimDriver`], the world and robot behind kitpick's robot
//!   interface, with fault injection for tests;
//! - rendering: `scene` and `bvh` (oriented boxes, cylinders, textures, a
//!   bounding-volume hierarchy), `camera` (time-of-flight depth), `stereo`
//!   (the body's stereo depth), `grey` (greyscale images with lighting),
//!   `caster` (frames cast in parallel), `marker_images` (printed markers);
//! - `shelf`: seeded single-shelf scenes for the perception's tests;
//! - `views` and `export`: named viewpoints and render sets with their ground truth as files.
//!
//! World frame: z up, the floor is z = 0; a rack's or the trolley's frame
//! has its origin on the floor at the middle of its front, x to the right
//! seen from the front, y into it. A shelf scene's frame `W`: x along the
//! shelf, y into it, z up, the board top at z = 0 and its front edge at y = 0.

pub mod arm;
mod bvh;
mod camera;
mod caster;
pub mod driver;
pub mod export;
mod grey;
mod hard;
pub mod marker_images;
pub mod motion_truth;
pub mod robot;
pub mod scenario;
mod scene;
mod shelf;
mod stereo;
pub mod views;
mod visibility;
pub mod world;

pub use bvh::Aabb;
pub use camera::{DepthCamera, DepthFrame, TofNoise};
pub use caster::{FrameCaster, Visibility};
pub use driver::{Faults, SimDriver, StopTruth};
pub use grey::{GreyBuffers, GreyCamera, GreyFrame, GreyLook, Lighting};
pub use robot::{CameraKind, CameraMount, GripReading, RobotConfig, SimRobot};
pub use scenario::{HardWorld, Scenario, ScenarioError, ScenarioFileError, Tier, DEFAULT_SCENARIO};
pub use scene::{
    CastShadow, Hit, Object, ObjectKind, Scene, ShadowEdge, Shape, Texture, TofSurface,
};
pub use shelf::{ShelfScene, ShelfSceneConfig};
pub use stereo::{StereoCamera, StereoNoise};
pub use world::{PoseRecord, World};
