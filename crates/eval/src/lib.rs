//! The evaluation's domain logic, apart from running kits (which needs a
//! robot and lives with the mission): what varies from kit to kit
//! ([`variation`]), the statistics of Table II ([`stats`], [`table`]), and
//! an evaluation split into shards that run on different machines and are
//! merged into the table one run would give ([`shard`]).

pub mod shard;
pub mod stats;
pub mod table;
pub mod variation;

pub use shard::{merge, MergeError, Shard, ShardError, ShardFile};
pub use stats::{mean_p95, wilson};
pub use table::{KitRecord, TableII};
pub use variation::varied_scenario;
