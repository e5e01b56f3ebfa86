//! Where the robot's signing key lives and which key a verification trusts.

use crate::error::CliError;
use kitpick_journal::{PublicKey, RobotKey};
use std::path::{Path, PathBuf};

/// The per-user key file: `$XDG_CONFIG_HOME/kitpick/robot.key`, else
/// `~/.config/kitpick/robot.key`.
pub fn default_key_path() -> Option<PathBuf> {
    let config = std::env::var_os("XDG_CONFIG_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".config")))?;
    Some(config.join("kitpick").join("robot.key"))
}

fn key_path(given: Option<&Path>) -> Result<PathBuf, CliError> {
    given
        .map(Path::to_path_buf)
        .or_else(default_key_path)
        .ok_or_else(|| {
            CliError::BadInput(
                "no home folder for the robot's signing key: give --signing-key FILE".into(),
            )
        })
}

/// The robot's signing key (created on first use); refused inside the
/// journal's folder, where whoever can rewrite the journal could also take the key.
pub fn signing_key(given: Option<&Path>, journal_dir: &Path) -> Result<RobotKey, CliError> {
    let path = key_path(given)?;
    let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    if abs(&path).starts_with(abs(journal_dir)) {
        return Err(CliError::BadInput(format!(
            "{}: the signing key must be kept outside the journal's folder {}",
            path.display(),
            journal_dir.display()
        )));
    }
    RobotKey::load_or_create(&path).map_err(CliError::Key)
}

/// The trusted public key for a verification: the given file (public or
/// secret key), else the local robot key's public part when it exists.
pub fn trusted_key(given: Option<&Path>) -> Result<Option<(PublicKey, PathBuf)>, CliError> {
    if let Some(p) = given {
        return PublicKey::from_file(p)
            .map(|k| Some((k, p.to_path_buf())))
            .map_err(CliError::Key);
    }
    match default_key_path().filter(|p| p.is_file()) {
        Some(p) => RobotKey::load(&p)
            .map(|k| Some((k.public(), p)))
            .map_err(CliError::Key),
        None => Ok(None),
    }
}
