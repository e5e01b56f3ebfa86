//! `--record FILE.mcap` and `--live [ADDR]`: a run for Foxglove, recorded
//! or served while it goes (kitpick-record does the work).

use crate::error::CliError;
use clap::Args;
use kitpick_record::{MissionRecorder, RecordError, Sinks};
use std::net::SocketAddr;
use std::path::PathBuf;

/// Where a run is shown to Foxglove.
#[derive(Args, Clone, Debug, Default)]
pub struct WatchArgs {
    /// Record the run for Foxglove into FILE (MCAP, zstd chunks): frame tree,
    /// the images and depth frames used, localization, base path and plan,
    /// safety detections and the journal (README: "Watch a run").
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Serve the same topics live over Foxglove's WebSocket protocol on ADDR
    /// [default: 127.0.0.1:8765; port 0 picks a free one]; open
    /// ws://ADDR in Foxglove. The run never waits for a viewer.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub live: Option<SocketAddr>,
}

impl WatchArgs {
    /// Opens the recording and/or the live view (nothing when neither is asked for).
    pub fn open(&self) -> Result<Option<MissionRecorder>, CliError> {
        if self.record.is_none() && self.live.is_none() {
            return Ok(None);
        }
        if let Some(p) = &self.record {
            if p.is_dir() {
                return Err(CliError::BadInput(format!(
                    "--record {}: is a folder; give a file name (e.g. run.mcap)",
                    p.display()
                )));
            }
        }
        let sinks = Sinks::open(self.record.as_deref(), self.live).map_err(|e| {
            let option = match e {
                RecordError::Serve { .. } => "--live",
                _ => "--record",
            };
            CliError::BadInput(format!("{option}: {e}"))
        })?;
        if let (Some(addr), Some(port)) = (self.live, sinks.live_port()) {
            // On stderr so scripts (and the live test) find the port chosen for port 0.
            errln!("kitpick: live view on ws://{}:{port}", addr.ip());
        }
        Ok(Some(MissionRecorder::new(sinks)))
    }
}

/// Finishes the recording (if any) and stops the live view.
pub fn close(recorder: Option<MissionRecorder>) -> Result<(), CliError> {
    match recorder {
        Some(r) => r.close().map_err(|e| CliError::Output(e.to_string())),
        None => Ok(()),
    }
}
