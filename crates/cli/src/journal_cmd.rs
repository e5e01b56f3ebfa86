//! `kitpick journal verify|show`: check a journal's hash chain and evidence,
//! print the record of a kit.

use crate::error::{CliError, EXIT_FAILED};
use clap::{Args, Subcommand};
use kitpick_journal::VerifyOptions;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `kitpick journal`.
#[derive(Args)]
pub struct JournalArgs {
    #[command(subcommand)]
    what: JournalCommand,
}

#[derive(Subcommand)]
enum JournalCommand {
    /// Check the hash chain, the sequence, every evidence file and every
    /// record's signature against a trusted key; exit 1 and name the first
    /// bad record when anything was changed, re-signed or cut off.
    Verify {
        /// The journal (journal.sqlite).
        file: PathBuf,
        /// The trusted public key (64 hex digits, as `journal public-key`
        /// prints it) or signing key file. Default: the local robot key
        /// ($XDG_CONFIG_HOME/kitpick/robot.key or ~/.config/kitpick/robot.key).
        #[arg(long, value_name = "FILE")]
        key: Option<PathBuf>,
        /// The head hash the kit report printed: records cut off after it are found.
        #[arg(long, value_name = "HASH")]
        head: Option<String>,
    },
    /// Print the public key (and its fingerprint) of the robot's signing
    /// key, for auditors to verify journals with (creates the key on first use).
    PublicKey {
        /// The signing key. Default: the local robot key.
        #[arg(long, value_name = "FILE")]
        signing_key: Option<PathBuf>,
    },
    /// Print the records (of one order).
    Show {
        /// The journal (journal.sqlite).
        file: PathBuf,
        /// Only this order.
        #[arg(long)]
        order: Option<String>,
        /// One JSON object per record.
        #[arg(long)]
        json: bool,
    },
}

/// Runs the command.
pub fn run(a: JournalArgs) -> Result<ExitCode, CliError> {
    // The journal is this command's input: a file that is missing or not a journal is bad input.
    let bad = |e: kitpick_journal::JournalError| CliError::BadInput(e.to_string());
    match a.what {
        JournalCommand::Verify { file, key, head } => {
            let trusted = crate::keys::trusted_key(key.as_deref())?;
            let opts = VerifyOptions {
                key: trusted.as_ref().map(|(k, _)| k),
                head: head.as_deref(),
            };
            let r = kitpick_journal::verify_with(&file, &opts).map_err(bad)?;
            let trust = match &trusted {
                Some((k, p)) => format!("trusted key {} ({})", k.fingerprint(), p.display()),
                None => "no trusted key".into(),
            };
            if let Some((seq, why)) = r.first_bad {
                errln!(
                    "{}: TAMPERED — record {seq}: {why} ({} records before it verified; {trust})",
                    file.display(),
                    r.records
                );
                return Ok(ExitCode::from(EXIT_FAILED));
            }
            let signed = r.records - r.unsigned;
            if trusted.is_none() && signed > 0 {
                return Err(CliError::BadInput(format!("{}: {signed} records are signed but there is no trusted key to check them: give --key FILE (the robot's public key)", file.display())));
            }
            let signatures = if r.unsigned == r.records {
                "UNSIGNED (a journal from before signing: no signature checked, only the unkeyed chain)".to_string()
            } else if r.unsigned > 0 {
                format!("records 1–{} unsigned (written before signing), the other {} signed by the {trust}", r.unsigned, r.signed)
            } else {
                format!("all {} signed by the {trust}", r.signed)
            };
            outln!(
                "{}: OK — {} records, hash chain intact, {} evidence files match their SHA-256, {signatures}; head {}",
                file.display(),
                r.records,
                r.evidence_files,
                r.head.as_deref().unwrap_or("-")
            );
            for o in &r.unfinished_orders {
                outln!("  order {o} has no order_finished record: interrupted (continue it with --resume), or records were cut off its end (check with --head HASH from its report)");
            }
            Ok(ExitCode::SUCCESS)
        }
        JournalCommand::PublicKey { signing_key } => {
            let path = match signing_key {
                Some(p) => p,
                None => crate::keys::default_key_path().ok_or_else(|| {
                    CliError::BadInput(
                        "no home folder for the robot's signing key: give --signing-key FILE"
                            .into(),
                    )
                })?,
            };
            let k = kitpick_journal::RobotKey::load_or_create(&path).map_err(CliError::Key)?;
            outln!("{}", k.public().hex());
            errln!(
                "fingerprint {} ({})",
                k.public().fingerprint(),
                path.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        JournalCommand::Show { file, order, json } => {
            match kitpick_journal::read(&file, order.as_deref()).map_err(bad) {
                Ok(records) => {
                    for r in &records {
                        if json {
                            outln!("{}", serde_json::to_string(r).unwrap_or_default());
                        } else {
                            let h = kitpick_mission::Event::from_record(r)
                                .map(|e| e.event.headline())
                                .unwrap_or_default();
                            let what = h.step.map(|s| format!(" {s}")).unwrap_or_default();
                            let ok = match h.ok {
                                Some(true) => " ✓",
                                Some(false) => " ✗",
                                None => "",
                            };
                            let reason = h.reason.map(|s| format!(" ({s})")).unwrap_or_default();
                            outln!(
                                "{:>5} {} {} {}{}{}{}{}{}",
                                r.seq,
                                r.ts_utc,
                                r.order_id.as_deref().unwrap_or("-"),
                                r.line.map(|l| format!("line {l} ")).unwrap_or_default(),
                                r.kind,
                                what,
                                ok,
                                reason,
                                if r.evidence.is_empty() {
                                    String::new()
                                } else {
                                    format!(" [{} evidence]", r.evidence.len())
                                }
                            );
                        }
                    }
                    if records.is_empty() {
                        errln!(
                            "{}: no records{}",
                            file.display(),
                            order.map(|o| format!(" for order {o}")).unwrap_or_default()
                        );
                    }
                    Ok(ExitCode::SUCCESS)
                }
                Err(e) => Err(e),
            }
        }
    }
}
