//! The CLI's errors and the one place that maps them to exit codes.

use kitpick_mission::{MissionError, StorageError};
use std::process::ExitCode;

/// Exit code: a line of the kit failed (after its retry), or a check found a problem.
pub const EXIT_FAILED: u8 = 1;
/// Exit code: bad input or usage (nothing moved, nothing was written).
pub const EXIT_BAD_INPUT: u8 = 2;
/// Exit code: the robot (or the perception) refused: `locate` found no container.
pub const EXIT_REFUSED: u8 = 3;
/// Exit code: the journal or an evidence file could not be written; the robot was stopped.
pub const EXIT_STORAGE: u8 = 4;
/// Exit code: interrupted (Ctrl-C; 128 + SIGINT as shells report it).
pub const EXIT_INTERRUPTED: u8 = 130;

/// Why a command could not do its work.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// Bad input or usage: a file that cannot be read or parsed, an order the
    /// site cannot do, a bad option. Nothing moved and nothing was written.
    #[error("{0}")]
    BadInput(String),
    /// The journal or an evidence file could not be written: the robot was
    /// stopped at once and the run ended (continue it with `--resume`).
    #[error("storage failure, robot stopped: {0}")]
    Storage(#[from] StorageError),
    /// A signing or trusted key file that cannot be read, created or understood.
    #[error("{0}")]
    Key(kitpick_journal::KeyError),
    /// The operator interrupted the run; the robot was stopped and the
    /// interruption journaled (continue with `--resume`).
    #[error("interrupted: robot stopped; continue with --resume")]
    Interrupted,
    /// A file the command writes (report, renders) could not be written.
    #[error("{0}")]
    Output(String),
    /// The robot refused (a login, the lease, the E-Stop, power) or could not be reached.
    #[error("{0}")]
    Robot(String),
}

impl CliError {
    /// The process exit code of this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::BadInput(_) | CliError::Key(_) => EXIT_BAD_INPUT,
            CliError::Storage(_) | CliError::Output(_) => EXIT_STORAGE,
            CliError::Interrupted => EXIT_INTERRUPTED,
            CliError::Robot(_) => EXIT_REFUSED,
        }
    }
}

impl From<MissionError> for CliError {
    fn from(e: MissionError) -> Self {
        match e {
            MissionError::Storage(s) => CliError::Storage(s),
            MissionError::Interrupted => CliError::Interrupted,
            e @ MissionError::Robot(_) => CliError::Robot(e.to_string()),
            e @ (MissionError::UnknownDictionary(_) | MissionError::InvalidOrder(_)) => {
                CliError::BadInput(e.to_string())
            }
        }
    }
}

impl From<kitpick_mission::sim_run::SimRunError> for CliError {
    fn from(e: kitpick_mission::sim_run::SimRunError) -> Self {
        use kitpick_mission::sim_run::SimRunError;
        match e {
            SimRunError::Mission(m) => m.into(),
            e @ (SimRunError::InvalidOrder(_) | SimRunError::Fault(_)) => {
                CliError::BadInput(e.to_string())
            }
        }
    }
}

impl From<kitpick_journal::JournalError> for CliError {
    fn from(e: kitpick_journal::JournalError) -> Self {
        CliError::Storage(StorageError::Journal(e))
    }
}

/// Prints the error as one line after the command's name and gives its exit code.
pub fn exit(command: &str, r: Result<ExitCode, CliError>) -> ExitCode {
    match r {
        Ok(code) => code,
        Err(e) => {
            errln!("kitpick {command}: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
