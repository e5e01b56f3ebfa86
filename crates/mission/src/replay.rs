//! A journaled localization, read back to be run again: its cloud (checked
//! against the hash the journal holds), what the localizer was asked and,
//! in simulation, the true grasp. This is how a failed localization on a
//! robot or in the evaluation is examined offline with `kitpick locate --replay`.

use crate::event::LocateQuery;
use kitpick_geometry::{Pose, PoseRecord};
use std::path::{Path, PathBuf};

/// Why a record cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The journal cannot be read.
    #[error(transparent)]
    Journal(#[from] kitpick_journal::JournalError),
    /// No record has that number.
    #[error("{journal}: no record {seq} (the journal has {records})")]
    NoRecord {
        /// The journal.
        journal: PathBuf,
        /// The number asked for.
        seq: i64,
        /// Records in the journal.
        records: usize,
    },
    /// The record is not a localization with its cloud.
    #[error(
        "{journal}: record {seq} is a {kind} record, not a localization with its hand depth cloud"
    )]
    NotALocalization {
        /// The journal.
        journal: PathBuf,
        /// The record.
        seq: i64,
        /// What it is.
        kind: String,
    },
    /// The cloud's file is missing or altered.
    #[error("{path}: {what}")]
    Evidence {
        /// The evidence file.
        path: PathBuf,
        /// What is wrong with it.
        what: String,
    },
}

/// A localization to run again.
#[derive(Debug, Clone)]
pub struct LocalizationReplay {
    /// The hand depth cloud's file (PCD), hash-checked.
    pub cloud: PathBuf,
    /// What the localizer was asked (`None` in journals written before it was recorded).
    pub query: Option<LocateQuery>,
    /// The simulator's true grasp in the camera frame, if recorded.
    pub truth_camera_grasp: Option<Pose>,
    /// Whether the mission accepted the localization.
    pub ok: bool,
}

/// Reads localization record `seq` of `journal`.
pub fn localization_replay(journal: &Path, seq: i64) -> Result<LocalizationReplay, ReplayError> {
    let records = kitpick_journal::read(journal, None)?;
    let Some(r) = records.iter().find(|r| r.seq == seq) else {
        return Err(ReplayError::NoRecord {
            journal: journal.to_path_buf(),
            seq,
            records: records.len(),
        });
    };
    let p = &r.payload;
    let cloud = r.evidence.iter().find(|e| e.role == "hand_depth");
    let (true, Some(cloud)) = (r.kind == "step" && p["step"] == "localize", cloud) else {
        let kind = match p["step"].as_str() {
            Some(step) if r.kind == "step" => format!("{step} step"),
            _ => r.kind.clone(),
        };
        return Err(ReplayError::NotALocalization {
            journal: journal.to_path_buf(),
            seq,
            kind,
        });
    };
    let path = journal
        .parent()
        .unwrap_or(Path::new("."))
        .join("evidence")
        .join(&cloud.file);
    let bytes = std::fs::read(&path).map_err(|e| ReplayError::Evidence {
        path: path.clone(),
        what: format!("cannot read the cloud: {e}"),
    })?;
    if kitpick_journal::sha256_hex(&bytes) != cloud.sha256 {
        return Err(ReplayError::Evidence {
            path,
            what: "the cloud differs from the one the journal recorded (hash mismatch)".into(),
        });
    }
    // Fields a journal may lack or hold malformed are read leniently: a
    // replay without them still runs, with the caller's settings.
    let query = serde_json::from_value::<LocateQuery>(p["query"].clone()).ok();
    let truth_camera_grasp = serde_json::from_value::<PoseRecord>(p["truth_camera_grasp"].clone())
        .ok()
        .map(|t| t.to_pose());
    Ok(LocalizationReplay {
        cloud: path,
        query,
        truth_camera_grasp,
        ok: p["ok"] == true,
    })
}
