//! An evaluation split over machines: `--shard K/M` runs every M-th kit
//! starting at the K-th and writes a [`ShardFile`]; [`merge`] checks that the
//! shards belong together and cover every kit once, and gives back the
//! records of the whole run, from which [`crate::TableII`] makes the same
//! table as one run of all kits. The batch scheduler (a Slurm array, a
//! Kubernetes indexed Job) is the distributed engine; this only splits and
//! merges.

use crate::table::KitRecord;
use kitpick_sim::Tier;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The share of an evaluation's kits one run takes: the `index`-th of
/// `count` (1-based, as array job indices usually are).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This shard, 1..=count.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

/// A malformed `--shard` value or shard file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShardError {
    /// Not of the form `K/M`.
    #[error("shard '{0}' is not of the form K/M (e.g. 2/8)")]
    Syntax(String),
    /// K outside 1..=M, or M = 0.
    #[error("shard {index}/{count}: K must be between 1 and M")]
    OutOfRange {
        /// K.
        index: usize,
        /// M.
        count: usize,
    },
    /// The file is not a shard result.
    #[error("not a kitpick shard result: {0}")]
    Format(String),
}

impl Shard {
    /// The whole evaluation as one shard.
    pub const WHOLE: Shard = Shard { index: 1, count: 1 };

    /// A checked shard.
    pub fn new(index: usize, count: usize) -> Result<Self, ShardError> {
        if count == 0 || index == 0 || index > count {
            return Err(ShardError::OutOfRange { index, count });
        }
        Ok(Self { index, count })
    }

    /// This shard's kits of an evaluation of `n` kits, 0-based, ascending:
    /// every `count`-th from `index − 1`. Round robin rather than blocks:
    /// shards get kits of every part of the seed range, and an interrupted
    /// array still leaves an even sample.
    pub fn kits(&self, n: usize) -> impl Iterator<Item = usize> + '_ {
        (self.index - 1..n).step_by(self.count)
    }
}

impl FromStr for Shard {
    type Err = ShardError;
    fn from_str(s: &str) -> Result<Self, ShardError> {
        let (k, m) = s
            .split_once('/')
            .ok_or_else(|| ShardError::Syntax(s.to_string()))?;
        let parse = |v: &str| {
            v.trim()
                .parse::<usize>()
                .map_err(|_| ShardError::Syntax(s.to_string()))
        };
        Shard::new(parse(k)?, parse(m)?)
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// Identifies shard result files (`format`).
pub const SHARD_FORMAT: &str = "kitpick-eval-kitting-shard";

/// What one shard of `kitpick eval kitting` writes (`--shard K/M --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardFile {
    /// Always [`SHARD_FORMAT`].
    pub format: String,
    /// Version of kitpick that ran it: shards of different versions may
    /// differ in the simulator and are not merged.
    pub kitpick_version: String,
    /// Kits in the whole evaluation.
    pub kits_total: usize,
    /// The evaluation's base seed (kit k has seed base + k).
    pub base_seed: u64,
    /// The world the kits ran in (`nominal` in shard files before it was recorded).
    #[serde(default)]
    pub world: Tier,
    /// Which shard this is.
    pub shard: Shard,
    /// Wall time of this shard, seconds (information only: not merged into the table).
    pub wall_time_s: f64,
    /// The shard's kits, in kit order.
    pub records: Vec<KitRecord>,
}

impl ShardFile {
    /// A shard result of this build of kitpick.
    pub fn new(
        kits_total: usize,
        base_seed: u64,
        world: Tier,
        shard: Shard,
        wall_time_s: f64,
        mut records: Vec<KitRecord>,
    ) -> Self {
        records.sort_by_key(|r| r.kit);
        Self {
            format: SHARD_FORMAT.to_string(),
            kitpick_version: env!("CARGO_PKG_VERSION").to_string(),
            kits_total,
            base_seed,
            world,
            shard,
            wall_time_s,
            records,
        }
    }

    /// Parses a shard result.
    pub fn from_json(text: &str) -> Result<Self, ShardError> {
        let f: ShardFile =
            serde_json::from_str(text).map_err(|e| ShardError::Format(e.to_string()))?;
        if f.format != SHARD_FORMAT {
            return Err(ShardError::Format(format!(
                "format is '{}', not '{SHARD_FORMAT}'",
                f.format
            )));
        }
        Shard::new(f.shard.index, f.shard.count)?;
        Ok(f)
    }

    /// The shard result as JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

/// Why shards cannot be merged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MergeError {
    /// Nothing given.
    #[error("no shard results given")]
    NoShards,
    /// A shard of another evaluation (kits, seed, shard count or version differ).
    #[error("{file}: {what} is {found}, but {first} has {expected}: not the same evaluation")]
    Mismatch {
        /// The file that differs.
        file: String,
        /// The first file, which the others are held to.
        first: String,
        /// What differs.
        what: &'static str,
        /// Its value in the first file.
        expected: String,
        /// Its value here.
        found: String,
    },
    /// The same shard twice.
    #[error("{file}: shard {shard} was already given by {other}")]
    Duplicate {
        /// The second file with the shard.
        file: String,
        /// The first one.
        other: String,
        /// The shard.
        shard: Shard,
    },
    /// Shards not given.
    #[error("shards missing: {}", missing.iter().map(|k| format!("{k}/{count}")).collect::<Vec<_>>().join(", "))]
    Missing {
        /// The missing shard indices.
        missing: Vec<usize>,
        /// Shard count.
        count: usize,
    },
    /// A shard whose records are not the kits of its share.
    #[error("{file}: records are not the kits of shard {shard} (kit {kit}: {why})")]
    WrongKits {
        /// The file.
        file: String,
        /// Its shard.
        shard: Shard,
        /// The first kit that does not fit (1-based).
        kit: usize,
        /// What is wrong with it.
        why: &'static str,
    },
}

/// The whole evaluation, put back together.
#[derive(Debug, Clone, PartialEq)]
pub struct Merged {
    /// Kits in all.
    pub kits_total: usize,
    /// Base seed.
    pub base_seed: u64,
    /// The world the kits ran in.
    pub world: Tier,
    /// Every kit's record, in kit order.
    pub records: Vec<KitRecord>,
    /// Sum of the shards' wall times, seconds.
    pub wall_time_sum_s: f64,
}

/// Merges shard results given as (file name, content): checks that they are
/// of one evaluation, that each shard is there once, and that each holds
/// exactly its kits with their seeds.
pub fn merge(shards: &[(String, ShardFile)]) -> Result<Merged, MergeError> {
    let (first_name, first) = shards.first().ok_or(MergeError::NoShards)?;
    let count = first.shard.count;
    let mut seen: Vec<Option<&str>> = vec![None; count];
    let mut records = Vec::with_capacity(first.kits_total);
    let mut wall = 0.0;
    for (name, s) in shards {
        let mismatch = |what, expected: String, found: String| MergeError::Mismatch {
            file: name.clone(),
            first: first_name.clone(),
            what,
            expected,
            found,
        };
        if s.kitpick_version != first.kitpick_version {
            return Err(mismatch(
                "kitpick version",
                first.kitpick_version.clone(),
                s.kitpick_version.clone(),
            ));
        }
        if s.kits_total != first.kits_total {
            return Err(mismatch(
                "kits in all",
                first.kits_total.to_string(),
                s.kits_total.to_string(),
            ));
        }
        if s.base_seed != first.base_seed {
            return Err(mismatch(
                "base seed",
                first.base_seed.to_string(),
                s.base_seed.to_string(),
            ));
        }
        if s.world != first.world {
            return Err(mismatch(
                "world",
                first.world.name().to_string(),
                s.world.name().to_string(),
            ));
        }
        if s.shard.count != count {
            return Err(mismatch(
                "shard count",
                count.to_string(),
                s.shard.count.to_string(),
            ));
        }
        let slot = &mut seen[s.shard.index - 1];
        if let Some(other) = slot {
            return Err(MergeError::Duplicate {
                file: name.clone(),
                other: other.to_string(),
                shard: s.shard,
            });
        }
        *slot = Some(name);
        let mut expected = s.shard.kits(s.kits_total);
        for r in &s.records {
            let wrong = |why| MergeError::WrongKits {
                file: name.clone(),
                shard: s.shard,
                kit: r.kit + 1,
                why,
            };
            match expected.next() {
                Some(k) if k == r.kit => {}
                Some(_) => return Err(wrong("not the next kit of the shard")),
                None => return Err(wrong("beyond the shard's kits")),
            }
            if r.seed != s.base_seed.wrapping_add(r.kit as u64) {
                return Err(wrong("seed is not base seed + kit index"));
            }
        }
        if let Some(k) = expected.next() {
            return Err(MergeError::WrongKits {
                file: name.clone(),
                shard: s.shard,
                kit: k + 1,
                why: "missing from the shard",
            });
        }
        records.extend(s.records.iter().cloned());
        wall += s.wall_time_s;
    }
    let missing: Vec<usize> = (1..=count).filter(|k| seen[k - 1].is_none()).collect();
    if !missing.is_empty() {
        return Err(MergeError::Missing { missing, count });
    }
    records.sort_by_key(|r| r.kit);
    Ok(Merged {
        kits_total: first.kits_total,
        base_seed: first.base_seed,
        world: first.world,
        records,
        wall_time_sum_s: wall,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::KitResult;
    use proptest::prelude::*;

    fn records(n: usize, seed: u64, shard: Shard) -> Vec<KitRecord> {
        shard
            .kits(n)
            .map(|k| KitRecord {
                kit: k,
                seed: seed + k as u64,
                result: KitResult::Error(format!("kit {k}")),
                needless_stops: 0,
                frames_rendered: 10,
                near_motion: Default::default(),
            })
            .collect()
    }

    fn file(n: usize, shard: Shard) -> (String, ShardFile) {
        (
            format!("s{shard}"),
            ShardFile::new(n, 5, Tier::Nominal, shard, 1.0, records(n, 5, shard)),
        )
    }

    #[test]
    fn shard_syntax() {
        assert_eq!("2/8".parse::<Shard>(), Ok(Shard { index: 2, count: 8 }));
        for bad in ["", "3", "0/2", "3/2", "1/0", "a/b", "1/2/3"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    proptest! {
        #[test]
        fn shards_partition_the_kits(n in 0usize..300, m in 1usize..20) {
            let mut all: Vec<usize> = (1..=m)
                .flat_map(|k| Shard::new(k, m).unwrap().kits(n).collect::<Vec<_>>())
                .collect();
            all.sort();
            prop_assert_eq!(all, (0..n).collect::<Vec<_>>());
        }
    }

    #[test]
    fn merge_puts_the_kits_back_in_order() {
        let parts: Vec<_> = [3, 1, 2]
            .map(|k| file(10, Shard::new(k, 3).unwrap()))
            .into();
        let m = merge(&parts).unwrap();
        assert_eq!(m.records, records(10, 5, Shard::WHOLE));
        assert_eq!(m.wall_time_sum_s, 3.0);
    }

    #[test]
    fn merge_refuses_what_does_not_belong_together() {
        let s = |k| Shard::new(k, 3).unwrap();
        assert_eq!(merge(&[]), Err(MergeError::NoShards));
        let e = merge(&[file(10, s(1)), file(10, s(3))]).unwrap_err();
        assert_eq!(e.to_string(), "shards missing: 2/3");
        let e = merge(&[file(10, s(1)), file(10, s(1))]).unwrap_err();
        assert!(matches!(e, MergeError::Duplicate { .. }), "{e}");
        let e = merge(&[file(10, s(1)), file(11, s(2))]).unwrap_err();
        assert!(e.to_string().contains("kits in all is 11"), "{e}");
        let mut other = file(10, s(2));
        other.1.base_seed = 6;
        assert!(merge(&[file(10, s(1)), other]).is_err());
        let mut short = file(10, s(2));
        short.1.records.pop();
        let e = merge(&[file(10, s(1)), short, file(10, s(3))]).unwrap_err();
        assert!(e.to_string().contains("missing from the shard"), "{e}");
        let mut wrong_seed = file(10, s(2));
        wrong_seed.1.records[0].seed += 1;
        assert!(merge(&[file(10, s(1)), wrong_seed, file(10, s(3))]).is_err());
        let mut hard = file(10, s(2));
        hard.1.world = Tier::Hard;
        let e = merge(&[file(10, s(1)), hard, file(10, s(3))]).unwrap_err();
        assert!(e.to_string().contains("world is hard"), "{e}");
    }

    #[test]
    fn shard_files_round_trip() {
        let (_, f) = file(7, Shard::new(2, 2).unwrap());
        assert_eq!(ShardFile::from_json(&f.to_json()), Ok(f));
        assert!(ShardFile::from_json("{}").is_err());
        assert!(ShardFile::from_json("not json").is_err());
    }
}
