//! kitpick's kitting mission on top of the robot interface: orders and
//! their validation against the site map, point-to-point planning, the
//! study's behaviours with one retry each, the safety layer alongside every
//! motion, and a GMP journal record for every step.

pub mod event;
pub mod mission;
pub mod observer;
pub mod order;
pub mod plan;
pub mod replay;
#[cfg(feature = "sim")]
pub mod sim_run;
#[cfg(any(test, feature = "sim"))]
pub mod sim_site;
pub mod site;
pub mod site_file;

pub use event::{Event, LocalizeRecord, LocateQuery, Step, StepDetail, StepRecord, TimedEvent};
pub use mission::{
    KitOutcome, LineOutcome, LineProgress, Mission, MissionConfig, MissionError, OnFailure,
    OrderProgress, Reason, StepError, StorageError,
};
pub use observer::{LocalizationSeen, Observer};
pub use order::{Order, OrderError, OrderLine};
pub use replay::{localization_replay, LocalizationReplay, ReplayError};
pub use site::SiteMap;
pub use site_file::SiteError;
