//! kitpick's simulator (seed of the warehouse simulator): a world of oriented
//! boxes (shelf boards, shelf fronts, containers, straps), a ray-casting depth
//! camera with a time-of-flight noise model, and a generator of seeded shelf
//! scenes with exact ground truth.
//!
//! World frame `W` of a shelf scene: x to the right along the shelf, y into
//! the shelf (away from the robot), z up; the top of the shelf board is z = 0
//! and its front edge is y = 0.

mod bvh;
mod camera;
mod caster;
pub mod driver;
pub mod export;
mod grey;
pub mod marker_images;
pub mod robot;
pub mod scenario;
mod scene;
mod shelf;
mod stereo;
pub mod views;
pub mod world;

pub use bvh::Aabb;
pub use camera::{DepthCamera, DepthFrame, TofNoise};
pub use caster::FrameCaster;
pub use driver::{Faults, SimDriver, StopTruth};
pub use grey::{GreyCamera, GreyFrame, GreyLook, Lighting};
pub use robot::{CameraKind, CameraMount, GripReading, RobotConfig, SimRobot};
pub use scenario::{Scenario, ScenarioError, DEFAULT_SCENARIO};
pub use scene::{Hit, Object, ObjectKind, Scene, Shape, Texture};
pub use shelf::{ShelfScene, ShelfSceneConfig};
pub use stereo::{StereoCamera, StereoNoise};
pub use world::{PoseRecord, World};
