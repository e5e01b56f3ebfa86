//! `kitpick journal verify|show`: check a journal's hash chain and evidence,
//! print the record of a kit.

use crate::error::{CliError, EXIT_FAILED};
use clap::{Args, Subcommand};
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
    /// Check the hash chain, the sequence and every evidence file; exit 1
    /// and name the first bad record when anything was changed.
    Verify {
        /// The journal (journal.sqlite).
        file: PathBuf,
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
        JournalCommand::Verify { file } => {
            let r = kitpick_journal::verify(&file).map_err(bad)?;
            match r.first_bad {
                None => {
                    println!("{}: OK — {} records, hash chain intact, {} evidence files match their SHA-256", file.display(), r.records, r.evidence_files);
                    Ok(ExitCode::SUCCESS)
                }
                Some((seq, why)) => {
                    eprintln!(
                        "{}: TAMPERED — record {seq}: {why} ({} records before it verified)",
                        file.display(),
                        r.records
                    );
                    Ok(ExitCode::from(EXIT_FAILED))
                }
            }
        }
        JournalCommand::Show { file, order, json } => {
            match kitpick_journal::read(&file, order.as_deref()).map_err(bad) {
                Ok(records) => {
                    for r in &records {
                        if json {
                            println!("{}", serde_json::to_string(r).unwrap_or_default());
                        } else {
                            let what = r
                                .payload
                                .get("step")
                                .and_then(|s| s.as_str())
                                .map(|s| format!(" {s}"))
                                .unwrap_or_default();
                            let ok = match r.payload.get("ok").and_then(|v| v.as_bool()) {
                                Some(true) => " ✓",
                                Some(false) => " ✗",
                                None => "",
                            };
                            let reason = r
                                .payload
                                .get("reason")
                                .and_then(|v| v.as_str())
                                .map(|s| format!(" ({s})"))
                                .unwrap_or_default();
                            println!(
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
                        eprintln!(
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
