//! kitpick's traceability journal, as GMP audit trails expect: every step of
//! a kitting run is an append-only record in an embedded SQLite database,
//! with a UTC timestamp, the robot ID and a SHA-256 hash chained to the
//! previous record; nothing is ever updated or deleted (triggers refuse it),
//! corrections are new records that say which record they correct and why.
//! Evidence (marker images, depth frames, localization pictures) is stored
//! beside the database as files named by their SHA-256 and referenced from
//! the records. Each append is its own durable transaction (WAL, synchronous
//! FULL), and evidence files are written and synced before the record that
//! names them, so a crash at any point loses nothing that was committed.
//!
//! The chain alone is unkeyed: anyone who can drop the triggers can rewrite
//! a record and recompute every hash after it. So each record's hash is also
//! signed with the robot's Ed25519 key ([`RobotKey`], kept outside the
//! journal's folder), and [`verify_with`] checks every signature against a
//! trusted public key. Journals written before signing verify as unsigned.

pub mod signing;

pub use signing::{KeyError, PublicKey, RobotKey};

use rusqlite::{params, Connection, OptionalExtension};
use serde::Serialize;
use serde_json::Value;
use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The previous-hash of the first record.
pub const GENESIS: &str = "0000000000000000000000000000000000000000000000000000000000000000";

/// A journal failure; every variant names the file it concerns.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    /// The SQLite database could not be opened, read or written.
    #[error("{}: {what}: {source}", path.display())]
    Database {
        /// The journal file.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// SQLite's error.
        #[source]
        source: rusqlite::Error,
    },
    /// A file or folder beside the journal (evidence) could not be written.
    #[error("{}: {what}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A record could not be encoded (does not happen with plain data).
    #[error("{}: cannot encode a record: {source}", path.display())]
    Encode {
        /// The journal file.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: serde_json::Error,
    },
    /// There is no journal at the path (reading and verifying never create one).
    #[error("{}: no such journal file", path.display())]
    NotFound {
        /// The path given.
        path: PathBuf,
    },
    /// A request the journal refuses (a correction without a reason, or of a record that does not exist).
    #[error("{}: {why}", path.display())]
    Refused {
        /// The journal file.
        path: PathBuf,
        /// Why.
        why: String,
    },
}

impl JournalError {
    /// The file the failure concerns.
    pub fn path(&self) -> &Path {
        match self {
            JournalError::Database { path, .. }
            | JournalError::Io { path, .. }
            | JournalError::Encode { path, .. }
            | JournalError::NotFound { path }
            | JournalError::Refused { path, .. } => path,
        }
    }
}

/// A storage fault to inject (the test double of a full or failing disk):
/// every write after the given number of successful ones fails, as a disk
/// that stays full would, until the journal is opened again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StorageFault {
    /// Records that may still be appended before every append fails.
    pub records_before_failure: Option<u64>,
    /// Evidence files that may still be stored before every store fails.
    pub evidence_before_failure: Option<u64>,
}

fn injected(what: &str, after: u64) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::StorageFull,
        format!("no space left on device (injected storage fault after {after} {what})"),
    )
}

/// A stored evidence file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct EvidenceRef {
    /// SHA-256 of the content, hex.
    pub sha256: String,
    /// File name inside the evidence folder (`<sha256>.<ext>`).
    pub file: String,
    /// What it shows (`rack_marker_image`, `hand_depth`, `localization_debug`, …).
    pub role: String,
}

/// A record to append.
#[derive(Debug, Clone)]
pub struct NewRecord {
    /// Order the record belongs to.
    pub order_id: Option<String>,
    /// Order line (1-based), if the record is about one.
    pub line: Option<u32>,
    /// Record kind (`order_received`, `step`, `line_outcome`, `safety_stop`, …).
    pub kind: String,
    /// Details.
    pub payload: Value,
    /// Evidence files.
    pub evidence: Vec<EvidenceRef>,
}

/// A stored record.
#[derive(Debug, Clone, Serialize)]
pub struct Record {
    /// Sequence number, from 1, without gaps.
    pub seq: i64,
    /// UTC time of writing (RFC 3339).
    pub ts_utc: String,
    /// Robot that wrote it.
    pub robot_id: String,
    /// Order.
    pub order_id: Option<String>,
    /// Order line.
    pub line: Option<u32>,
    /// Kind.
    pub kind: String,
    /// Details.
    pub payload: Value,
    /// Evidence files.
    pub evidence: Vec<EvidenceRef>,
    /// Hash of the previous record.
    pub prev_hash: String,
    /// This record's hash.
    pub hash: String,
    /// Ed25519 signature of the hash by the robot's key, hex (None in
    /// journals written before signing).
    pub signature: Option<String>,
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// SHA-256 of bytes, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

#[allow(clippy::too_many_arguments)]
fn record_hash(
    prev: &str,
    seq: i64,
    ts: &str,
    robot: &str,
    order: Option<&str>,
    line: Option<u32>,
    kind: &str,
    payload: &str,
    evidence: &str,
) -> String {
    let mut h = Sha256::new();
    for part in [
        prev,
        &seq.to_string(),
        ts,
        robot,
        order.unwrap_or(""),
        &line.map(|l| l.to_string()).unwrap_or_default(),
        kind,
        payload,
        evidence,
    ] {
        h.update(part.as_bytes());
        h.update([0x1f]); // unit separator: fields cannot run into each other
    }
    hex(&h.finalize())
}

/// An open journal (one writer).
pub struct Journal {
    conn: Connection,
    path: PathBuf,
    evidence_dir: PathBuf,
    robot_id: String,
    last: Option<(i64, String)>,
    fault: StorageFault,
    signer: Option<RobotKey>,
    /// Records appended and evidence files stored since opening (for the fault).
    appended: u64,
    stored: u64,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS records (
    seq INTEGER PRIMARY KEY,
    ts_utc TEXT NOT NULL,
    robot_id TEXT NOT NULL,
    order_id TEXT,
    line INTEGER,
    kind TEXT NOT NULL,
    payload TEXT NOT NULL,
    evidence TEXT NOT NULL,
    prev_hash TEXT NOT NULL,
    hash TEXT NOT NULL,
    signature TEXT
);
CREATE TRIGGER IF NOT EXISTS records_append_only_update BEFORE UPDATE ON records
    BEGIN SELECT RAISE(ABORT, 'the journal is append-only: records cannot be changed'); END;
CREATE TRIGGER IF NOT EXISTS records_append_only_delete BEFORE DELETE ON records
    BEGIN SELECT RAISE(ABORT, 'the journal is append-only: records cannot be deleted'); END;
CREATE INDEX IF NOT EXISTS records_order ON records(order_id, line);
";

impl Journal {
    /// Opens (creating if needed) the journal at `path`; evidence goes to
    /// `evidence/` beside it. `robot_id` is written into every record.
    pub fn open(path: &Path, robot_id: &str) -> Result<Self, JournalError> {
        let db = |what: &'static str| {
            move |source| JournalError::Database {
                path: path.to_path_buf(),
                what,
                source,
            }
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| JournalError::Io {
                path: dir.to_path_buf(),
                what: "cannot create the journal's folder",
                source,
            })?;
        }
        if !path.exists() {
            Self::create_whole(path)?;
        }
        let conn = Connection::open(path).map_err(db("cannot open"))?;
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(db("cannot switch to WAL"))?;
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(db("cannot make writes durable"))?;
        conn.execute_batch(SCHEMA)
            .map_err(db("not a kitpick journal or unwritable"))?;
        // Journals from before signing get the column (their records stay unsigned).
        if !has_signature_column(&conn).map_err(db("not a kitpick journal"))? {
            conn.execute_batch("ALTER TABLE records ADD COLUMN signature TEXT")
                .map_err(db("cannot add the signature column"))?;
        }
        let last = conn
            .query_row(
                "SELECT seq, hash FROM records ORDER BY seq DESC LIMIT 1",
                [],
                |r| Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?)),
            )
            .optional()
            .map_err(db("cannot read the last record"))?;
        let evidence_dir = path.parent().unwrap_or(Path::new(".")).join("evidence");
        std::fs::create_dir_all(&evidence_dir).map_err(|source| JournalError::Io {
            path: evidence_dir.clone(),
            what: "cannot create the evidence folder",
            source,
        })?;
        Ok(Self {
            conn,
            path: path.to_path_buf(),
            evidence_dir,
            robot_id: robot_id.to_string(),
            last,
            fault: StorageFault::default(),
            signer: None,
            appended: 0,
            stored: 0,
        })
    }

    /// Creates a new journal with its schema beside `path` and links it into
    /// place, so that a journal file, once it exists, always has its tables:
    /// a reader (`journal show` while a run is starting) or a kill during the
    /// creation never finds an empty database under the journal's name.
    fn create_whole(path: &Path) -> Result<(), JournalError> {
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        let staging = path.with_file_name(format!(".{name}.creating-{}", std::process::id()));
        let db = |what: &'static str| {
            let path = staging.clone();
            move |source| JournalError::Database { path, what, source }
        };
        let _ = std::fs::remove_file(&staging);
        {
            let conn = Connection::open(&staging).map_err(db("cannot create"))?;
            // The staging copy stays in rollback mode: it is one file to link.
            conn.execute_batch(SCHEMA)
                .map_err(db("cannot write the schema"))?;
        }
        // A hard link does not replace: another process that created the
        // journal first keeps its file, and this one opens that. Where it
        // fails otherwise (a file system without hard links), the plain
        // open that follows creates the journal, as before.
        let _ = std::fs::hard_link(&staging, path);
        let _ = std::fs::remove_file(&staging);
        Ok(())
    }

    /// The journal file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Signs every record appended from now on with `key`.
    pub fn sign_with(&mut self, key: RobotKey) {
        self.signer = Some(key);
    }

    /// The public key records are signed with, if any.
    pub fn public_key(&self) -> Option<PublicKey> {
        self.signer.as_ref().map(RobotKey::public)
    }

    /// Injects a storage fault (counted from now): the test double of a disk
    /// that fills up, for proving that no write failure goes unnoticed.
    pub fn inject_fault(&mut self, fault: StorageFault) {
        self.fault = fault;
        self.appended = 0;
        self.stored = 0;
    }

    /// The evidence folder.
    pub fn evidence_dir(&self) -> &Path {
        &self.evidence_dir
    }

    /// Stores evidence bytes as `<sha256>.<ext>` (written to a temporary
    /// name, synced, then renamed, so a file under its final name is always complete).
    pub fn store_evidence(
        &mut self,
        bytes: &[u8],
        ext: &str,
        role: &str,
    ) -> Result<EvidenceRef, JournalError> {
        let sha = sha256_hex(bytes);
        let file = format!("{sha}.{ext}");
        let dest = self.evidence_dir.join(&file);
        if let Some(n) = self
            .fault
            .evidence_before_failure
            .filter(|&n| self.stored >= n)
        {
            return Err(JournalError::Io {
                path: dest,
                what: "cannot store evidence",
                source: injected("evidence files", n),
            });
        }
        if !dest.exists() {
            let tmp = self.evidence_dir.join(format!(".{file}.tmp"));
            let write = || -> std::io::Result<()> {
                let mut f = std::fs::File::create(&tmp)?;
                f.write_all(bytes)?;
                f.sync_all()?;
                std::fs::rename(&tmp, &dest)
            };
            write().map_err(|source| JournalError::Io {
                path: dest.clone(),
                what: "cannot store evidence",
                source,
            })?;
        }
        self.stored += 1;
        Ok(EvidenceRef {
            sha256: sha,
            file,
            role: role.to_string(),
        })
    }

    /// Appends a record (one durable transaction) and returns it.
    pub fn append(&mut self, r: NewRecord) -> Result<Record, JournalError> {
        let (seq, prev) = match &self.last {
            Some((s, h)) => (s + 1, h.clone()),
            None => (1, GENESIS.to_string()),
        };
        if let Some(n) = self
            .fault
            .records_before_failure
            .filter(|&n| self.appended >= n)
        {
            return Err(JournalError::Io {
                path: self.path.clone(),
                what: "cannot append a record",
                source: injected("records", n),
            });
        }
        let ts = humantime::format_rfc3339_micros(std::time::SystemTime::now()).to_string();
        // A `Value` always serializes (its map keys are strings).
        let payload = r.payload.to_string();
        let evidence =
            serde_json::to_string(&r.evidence).map_err(|source| JournalError::Encode {
                path: self.path.clone(),
                source,
            })?;
        let hash = record_hash(
            &prev,
            seq,
            &ts,
            &self.robot_id,
            r.order_id.as_deref(),
            r.line,
            &r.kind,
            &payload,
            &evidence,
        );
        let signature = self.signer.as_ref().map(|k| k.sign(&hash));
        self.conn
            .execute(
                "INSERT INTO records (seq, ts_utc, robot_id, order_id, line, kind, payload, evidence, prev_hash, hash, signature) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
                params![seq, ts, self.robot_id, r.order_id, r.line, r.kind, payload, evidence, prev, hash, signature],
            )
            .map_err(|source| JournalError::Database {
                path: self.path.clone(),
                what: "cannot append a record",
                source,
            })?;
        self.appended += 1;
        self.last = Some((seq, hash.clone()));
        Ok(Record {
            seq,
            ts_utc: ts,
            robot_id: self.robot_id.clone(),
            order_id: r.order_id,
            line: r.line,
            kind: r.kind,
            payload: r.payload,
            evidence: r.evidence,
            prev_hash: prev,
            hash,
            signature,
        })
    }

    /// Corrects record `seq` the GMP way: nothing is changed, a new
    /// `correction` record names the corrected record, the reason and the
    /// corrected values.
    pub fn correct(
        &mut self,
        seq: i64,
        reason: &str,
        corrected: Value,
    ) -> Result<Record, JournalError> {
        if reason.trim().is_empty() {
            return Err(JournalError::Refused {
                path: self.path.clone(),
                why: "a correction needs a reason".into(),
            });
        }
        let target = self
            .records(None)?
            .into_iter()
            .find(|r| r.seq == seq)
            .ok_or_else(|| JournalError::Refused {
                path: self.path.clone(),
                why: format!("no record {seq} to correct"),
            })?;
        self.append(NewRecord {
            order_id: target.order_id,
            line: target.line,
            kind: "correction".into(),
            payload: serde_json::json!({"corrects_seq": seq, "corrects_hash": target.hash, "reason": reason, "corrected": corrected}),
            evidence: vec![],
        })
    }

    /// All records (of one order when given), in sequence.
    pub fn records(&self, order: Option<&str>) -> Result<Vec<Record>, JournalError> {
        read_records(&self.conn, order).map_err(|source| JournalError::Database {
            path: self.path.clone(),
            what: "cannot read records",
            source,
        })
    }
}

fn has_signature_column(conn: &Connection) -> rusqlite::Result<bool> {
    let mut st = conn.prepare("SELECT name FROM pragma_table_info('records')")?;
    let names: Vec<String> = st.query_map([], |r| r.get(0))?.collect::<Result<_, _>>()?;
    Ok(names.iter().any(|n| n == "signature"))
}

/// The columns of a record, `signature` as NULL in journals from before signing.
fn select_records(conn: &Connection, filter: &str) -> rusqlite::Result<String> {
    let sig = if has_signature_column(conn)? {
        "signature"
    } else {
        "NULL"
    };
    Ok(format!("SELECT seq, ts_utc, robot_id, order_id, line, kind, payload, evidence, prev_hash, hash, {sig} FROM records {filter} ORDER BY seq"))
}

fn read_records(conn: &Connection, order: Option<&str>) -> rusqlite::Result<Vec<Record>> {
    let mut st = conn.prepare(&select_records(
        conn,
        "WHERE (?1 IS NULL OR order_id = ?1)",
    )?)?;
    let rows = st.query_map(params![order], |r| {
        let payload: String = r.get(6)?;
        let evidence: String = r.get(7)?;
        Ok(Record {
            seq: r.get(0)?,
            ts_utc: r.get(1)?,
            robot_id: r.get(2)?,
            order_id: r.get(3)?,
            line: r.get(4)?,
            kind: r.get(5)?,
            payload: serde_json::from_str(&payload).unwrap_or(Value::String(payload)),
            evidence: serde_json::from_str(&evidence).unwrap_or_default(),
            prev_hash: r.get(8)?,
            hash: r.get(9)?,
            signature: r.get(10)?,
        })
    })?;
    rows.collect()
}

/// The record kind that closes an order: its last record, written when
/// the order finished (a journal whose order lacks it was interrupted, or
/// had its end cut off: compare the head hash the kit report printed).
pub const ORDER_FINISHED: &str = "order_finished";

/// What to check a journal against.
#[derive(Debug, Clone, Copy, Default)]
pub struct VerifyOptions<'a> {
    /// The trusted public key every signature must verify against (None:
    /// signatures are not checked, only the chain and the evidence).
    pub key: Option<&'a PublicKey>,
    /// The head hash a kit report printed: the record with this hash must
    /// be in the journal (records cut off the end are found by it).
    pub head: Option<&'a str>,
}

/// What a verification found.
#[derive(Debug, Clone, PartialEq)]
pub struct VerifyReport {
    /// Records checked.
    pub records: usize,
    /// Evidence files checked.
    pub evidence_files: usize,
    /// The first bad record and why, if any.
    pub first_bad: Option<(i64, String)>,
    /// Records whose signature verified against the trusted key.
    pub signed: usize,
    /// Records without a signature (written before signing).
    pub unsigned: usize,
    /// Hash of the last record (the journal's head).
    pub head: Option<String>,
    /// Orders with records but without their closing [`ORDER_FINISHED`] record.
    pub unfinished_orders: Vec<String>,
}

/// Checks the hash chain, the sequence and every evidence file's hash (no
/// signatures: see [`verify_with`]).
pub fn verify(path: &Path) -> Result<VerifyReport, JournalError> {
    verify_with(path, &VerifyOptions::default())
}

type Row = (
    i64,
    String,
    String,
    Option<String>,
    Option<u32>,
    String,
    String,
    String,
    String,
    String,
    Option<String>,
);

/// Checks the hash chain, the sequence, every evidence file's hash, every
/// signature against the trusted key (when given; a journal whose records
/// are all unsigned is reported as such, and unsigned records after signed
/// ones are bad), and that the head hash (when given) is in the journal.
pub fn verify_with(path: &Path, opts: &VerifyOptions) -> Result<VerifyReport, JournalError> {
    let conn = open_read_only(path)?;
    let db = |what: &'static str| {
        move |source| JournalError::Database {
            path: path.to_path_buf(),
            what,
            source,
        }
    };
    let sql = select_records(&conn, "").map_err(db("not a kitpick journal"))?;
    let mut st = conn.prepare(&sql).map_err(db("not a kitpick journal"))?;
    let rows: Vec<Row> = st
        .query_map([], |r| {
            Ok((
                r.get(0)?,
                r.get(1)?,
                r.get(2)?,
                r.get(3)?,
                r.get(4)?,
                r.get(5)?,
                r.get(6)?,
                r.get(7)?,
                r.get(8)?,
                r.get(9)?,
                r.get(10)?,
            ))
        })
        .and_then(|it| it.collect())
        .map_err(db("cannot read records"))?;
    let evidence_dir = path.parent().unwrap_or(Path::new(".")).join("evidence");
    let mut report = VerifyReport {
        records: 0,
        evidence_files: 0,
        first_bad: None,
        signed: 0,
        unsigned: 0,
        head: None,
        unfinished_orders: vec![],
    };
    let mut prev = GENESIS.to_string();
    let mut open_orders: Vec<String> = Vec::new();
    for (k, (seq, ts, robot, order, line, kind, payload, evidence, prev_hash, hash, sig)) in
        rows.iter().enumerate()
    {
        let bad = |mut report: VerifyReport, why: String| {
            report.first_bad = Some((*seq, why));
            Ok(report)
        };
        if *seq != k as i64 + 1 {
            return bad(
                report,
                format!("sequence gap: expected record {}, found {seq}", k + 1),
            );
        }
        if *prev_hash != prev {
            return bad(
                report,
                "its previous-hash does not match the record before it".into(),
            );
        }
        let h = record_hash(
            prev_hash,
            *seq,
            ts,
            robot,
            order.as_deref(),
            *line,
            kind,
            payload,
            evidence,
        );
        if h != *hash {
            return bad(
                report,
                "its content does not match its hash (changed after writing)".into(),
            );
        }
        if let Some(key) = opts.key {
            match sig {
                Some(sig) if key.verifies(hash, sig) => report.signed += 1,
                Some(_) => {
                    return bad(
                        report,
                        format!(
                            "its signature is not by the trusted key {} (rewritten, or signed with another key)",
                            key.fingerprint()
                        ),
                    )
                }
                None if report.signed > 0 => {
                    return bad(report, "unsigned, after signed records".into())
                }
                None => report.unsigned += 1,
            }
        } else if sig.is_none() {
            report.unsigned += 1;
        }
        let refs: Vec<EvidenceRef> = match serde_json::from_str(evidence) {
            Ok(r) => r,
            Err(x) => return bad(report, format!("unreadable evidence list: {x}")),
        };
        for r in refs {
            match std::fs::read(evidence_dir.join(&r.file)) {
                Ok(bytes) if sha256_hex(&bytes) == r.sha256 => report.evidence_files += 1,
                Ok(_) => {
                    return bad(
                        report,
                        format!("evidence {} does not match its SHA-256", r.file),
                    )
                }
                Err(x) => return bad(report, format!("evidence {} is missing: {x}", r.file)),
            }
        }
        if let Some(o) = order {
            if kind == ORDER_FINISHED {
                open_orders.retain(|x| x != o);
            } else if !open_orders.contains(o) && kind != "correction" {
                open_orders.push(o.clone());
            }
        }
        report.records = k + 1;
        report.head = Some(hash.clone());
        prev = hash.clone();
    }
    report.unfinished_orders = open_orders;
    if let Some(head) = opts.head {
        if !rows.iter().any(|r| r.9 == head) {
            report.first_bad = Some((
                rows.len() as i64 + 1,
                format!(
                    "missing: the journal ends at record {} but the head {head} is not in it (records cut off the end)",
                    rows.len()
                ),
            ));
        }
    }
    Ok(report)
}

/// Reads all records of a journal file (read-only).
pub fn read(path: &Path, order: Option<&str>) -> Result<Vec<Record>, JournalError> {
    let conn = open_read_only(path)?;
    read_records(&conn, order).map_err(|source| JournalError::Database {
        path: path.to_path_buf(),
        what: "not a kitpick journal",
        source,
    })
}

/// Opens an existing journal read-only (never creating one).
fn open_read_only(path: &Path) -> Result<Connection, JournalError> {
    if !path.is_file() {
        return Err(JournalError::NotFound {
            path: path.to_path_buf(),
        });
    }
    Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY).map_err(
        |source| JournalError::Database {
            path: path.to_path_buf(),
            what: "cannot open",
            source,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh folder, removed when the test ends.
    fn tmpdir(name: &str) -> tempfile::TempDir {
        tempfile::Builder::new()
            .prefix(&format!("kitpick-journal-{name}-"))
            .tempdir()
            .unwrap()
    }

    fn rec(kind: &str, line: Option<u32>) -> NewRecord {
        NewRecord {
            order_id: Some("K1".into()),
            line,
            kind: kind.into(),
            payload: serde_json::json!({"x": 1}),
            evidence: vec![],
        }
    }

    #[test]
    fn chain_verifies_and_survives_reopening() {
        let d_dir = tmpdir("chain");
        let d = d_dir.path();
        let p = d.join("journal.sqlite");
        {
            let mut j = Journal::open(&p, "spot-01").unwrap();
            let ev = j
                .store_evidence(b"image bytes", "png", "rack_marker_image")
                .unwrap();
            j.append(NewRecord {
                evidence: vec![ev],
                ..rec("order_received", None)
            })
            .unwrap();
            j.append(rec("step", Some(1))).unwrap();
        }
        let mut j = Journal::open(&p, "spot-01").unwrap();
        let r = j.append(rec("line_outcome", Some(1))).unwrap();
        assert_eq!(r.seq, 3);
        let v = verify(&p).unwrap();
        assert_eq!(
            (v.records, v.evidence_files, v.first_bad, v.unsigned),
            (3, 1, None, 3)
        );
        assert_eq!(v.head.as_deref(), Some(r.hash.as_str()));
        assert_eq!(j.records(Some("K1")).unwrap().len(), 3);
        assert_eq!(j.records(Some("other")).unwrap().len(), 0);
    }

    #[test]
    fn a_new_journal_appears_with_its_tables_and_leaves_no_staging_file() {
        let d_dir = tmpdir("whole");
        let d = d_dir.path();
        let p = d.join("journal.sqlite");
        let j = Journal::open(&p, "spot-01").unwrap();
        // A second reader sees an empty journal, not "not a kitpick journal".
        assert_eq!(read(&p, None).unwrap().len(), 0);
        drop(j);
        let names: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(!names.iter().any(|n| n.contains("creating")), "{names:?}");
    }

    #[test]
    fn corrections_are_new_records_with_a_reason() {
        let d_dir = tmpdir("correct");
        let d = d_dir.path();
        let p = d.join("journal.sqlite");
        let mut j = Journal::open(&p, "spot-01").unwrap();
        j.append(rec("step", Some(1))).unwrap();
        let c = j
            .correct(
                1,
                "slot misread by the operator",
                serde_json::json!({"slot": [1, 2]}),
            )
            .unwrap();
        assert_eq!((c.seq, c.kind.as_str(), c.line), (2, "correction", Some(1)));
        assert_eq!(c.payload["corrects_seq"], 1);
        assert_eq!(
            j.records(None).unwrap()[0].payload["x"],
            1,
            "the original stays as it was"
        );
        assert!(j.correct(9, "x", Value::Null).is_err());
        assert!(j.correct(1, " ", Value::Null).is_err());
        assert!(verify(&p).unwrap().first_bad.is_none());
    }

    #[test]
    fn updates_and_deletes_are_refused() {
        let d_dir = tmpdir("append-only");
        let d = d_dir.path();
        let p = d.join("journal.sqlite");
        let mut j = Journal::open(&p, "spot-01").unwrap();
        j.append(rec("step", Some(1))).unwrap();
        let c = Connection::open(&p).unwrap();
        assert!(c.execute("UPDATE records SET kind = 'x'", []).is_err());
        assert!(c.execute("DELETE FROM records", []).is_err());
    }

    #[test]
    fn tampering_is_found_at_the_first_bad_record() {
        let d_dir = tmpdir("tamper");
        let d = d_dir.path();
        let p = d.join("journal.sqlite");
        let mut j = Journal::open(&p, "spot-01").unwrap();
        for i in 0..5 {
            j.append(rec("step", Some(i))).unwrap();
        }
        let ev = j.store_evidence(b"depth", "pcd", "hand_depth").unwrap();
        j.append(NewRecord {
            evidence: vec![ev.clone()],
            ..rec("step", Some(9))
        })
        .unwrap();
        drop(j);
        assert!(verify(&p).unwrap().first_bad.is_none());
        // Someone edits record 3 behind the triggers' back.
        let c = Connection::open(&p).unwrap();
        c.execute_batch("DROP TRIGGER records_append_only_update; UPDATE records SET payload = '{\"x\":2}' WHERE seq = 3;").unwrap();
        let v = verify(&p).unwrap();
        assert_eq!(v.first_bad.as_ref().map(|b| b.0), Some(3), "{v:?}");
        // An evidence file changed.
        let d2_dir = tmpdir("tamper2");
        let d2 = d2_dir.path();
        let p2 = d2.join("journal.sqlite");
        let mut j = Journal::open(&p2, "spot-01").unwrap();
        let ev = j.store_evidence(b"depth", "pcd", "hand_depth").unwrap();
        j.append(NewRecord {
            evidence: vec![ev.clone()],
            ..rec("step", Some(1))
        })
        .unwrap();
        std::fs::write(d2.join("evidence").join(&ev.file), b"other").unwrap();
        let v = verify(&p2).unwrap();
        assert!(v.first_bad.unwrap().1.contains("SHA-256"));
    }

    #[test]
    fn an_injected_storage_fault_fails_every_write_after_n_and_loses_nothing_before() {
        let d_dir = tmpdir("fault");
        let d = d_dir.path();
        let p = d.join("journal.sqlite");
        let mut j = Journal::open(&p, "spot-01").unwrap();
        j.append(rec("step", Some(1))).unwrap();
        j.inject_fault(StorageFault {
            records_before_failure: Some(2),
            evidence_before_failure: Some(1),
        });
        j.append(rec("step", Some(1))).unwrap();
        j.append(rec("step", Some(1))).unwrap();
        for _ in 0..2 {
            let e = j.append(rec("step", Some(2))).unwrap_err();
            assert_eq!(e.path(), p.as_path());
            assert!(e.to_string().contains("no space left"), "{e}");
        }
        j.store_evidence(b"one", "png", "x").unwrap();
        let e = j.store_evidence(b"two", "png", "x").unwrap_err();
        assert!(e.to_string().contains("evidence"), "{e}");
        assert!(e.path().starts_with(d.join("evidence")), "{e}");
        drop(j);
        let v = verify(&p).unwrap();
        assert_eq!((v.records, v.first_bad), (3, None));
        // Opened again (space freed), the chain goes on from the last record.
        let mut j = Journal::open(&p, "spot-01").unwrap();
        assert_eq!(j.append(rec("step", Some(2))).unwrap().seq, 4);
        assert!(verify(&p).unwrap().first_bad.is_none());
    }

    /// A signed journal of one finished order (journal in `d/kit/`, key in
    /// `d/keys/`), with its folder `d`, which the caller keeps while it works.
    fn signed_journal(name: &str) -> (tempfile::TempDir, PathBuf, RobotKey, Vec<Record>) {
        let d_dir = tmpdir(name);
        let d = d_dir.path();
        let key = RobotKey::load_or_create(&d.join("keys").join("robot.key")).unwrap();
        let p = d.join("kit").join("journal.sqlite");
        let mut j = Journal::open(&p, "spot-01").unwrap();
        j.sign_with(RobotKey::load(key.path()).unwrap());
        j.append(rec("order_received", None)).unwrap();
        let ev = j
            .store_evidence(b"hand depth", "pcd", "hand_depth")
            .unwrap();
        j.append(NewRecord {
            evidence: vec![ev],
            ..rec("step", Some(1))
        })
        .unwrap();
        j.append(NewRecord {
            payload: serde_json::json!({"step": "localize", "translation_error_mm": 1.21}),
            ..rec("step", Some(1))
        })
        .unwrap();
        j.append(rec("line_outcome", Some(1))).unwrap();
        j.append(rec(ORDER_FINISHED, None)).unwrap();
        let recs = j.records(None).unwrap();
        (d_dir, p, key, recs)
    }

    /// The forgery an auditor fears: triggers dropped, `change` applied to
    /// record `from`, the chain recomputed from there with the documented
    /// scheme, and (optionally) every record from there re-signed with `key`.
    fn forge(p: &Path, from: i64, change: &str, key: Option<&RobotKey>) {
        let c = Connection::open(p).unwrap();
        c.execute_batch(
            "DROP TRIGGER IF EXISTS records_append_only_update; DROP TRIGGER IF EXISTS records_append_only_delete;",
        )
        .unwrap();
        c.execute_batch(change).unwrap();
        type Fields = (
            i64,
            String,
            String,
            Option<String>,
            Option<u32>,
            String,
            String,
            String,
        );
        let rows: Vec<Fields> = c
            .prepare("SELECT seq, ts_utc, robot_id, order_id, line, kind, payload, evidence FROM records ORDER BY seq")
            .unwrap()
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?, r.get(5)?, r.get(6)?, r.get(7)?)))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        let mut prev = GENESIS.to_string();
        for (seq, ts, robot, order, line, kind, payload, evidence) in rows {
            let h = record_hash(
                &prev,
                seq,
                &ts,
                &robot,
                order.as_deref(),
                line,
                &kind,
                &payload,
                &evidence,
            );
            if seq >= from {
                c.execute(
                    "UPDATE records SET prev_hash = ?1, hash = ?2 WHERE seq = ?3",
                    params![prev, h, seq],
                )
                .unwrap();
                if let Some(k) = key {
                    c.execute(
                        "UPDATE records SET signature = ?1 WHERE seq = ?2",
                        params![k.sign(&h), seq],
                    )
                    .unwrap();
                }
            }
            prev = h;
        }
    }

    fn check(p: &Path, key: &RobotKey) -> VerifyReport {
        verify_with(
            p,
            &VerifyOptions {
                key: Some(&key.public()),
                head: None,
            },
        )
        .unwrap()
    }

    #[test]
    fn every_record_is_signed_and_verifies_against_the_robot_key_only() {
        let (_dir, p, key, recs) = signed_journal("signed");
        assert!(recs.iter().all(|r| r.signature.is_some()));
        let v = check(&p, &key);
        assert_eq!(
            (v.first_bad.clone(), v.signed, v.unsigned),
            (None, 5, 0),
            "{v:?}"
        );
        assert_eq!(v.head.as_deref(), Some(recs[4].hash.as_str()));
        assert!(v.unfinished_orders.is_empty());
        let other =
            RobotKey::load_or_create(&p.parent().unwrap().join("../keys/other.key")).unwrap();
        let v = check(&p, &other);
        assert_eq!(
            v.first_bad.map(|b| b.0),
            Some(1),
            "another key is not trusted"
        );
    }

    #[test]
    fn a_rechained_forgery_with_the_triggers_dropped_fails_at_the_changed_record() {
        let (_dir, p, key, _) = signed_journal("forged");
        // Without signatures the forgery passes: the chain is unkeyed.
        forge(&p, 3, "UPDATE records SET payload = '{\"step\":\"localize\",\"translation_error_mm\":0.1}' WHERE seq = 3", None);
        assert_eq!(verify(&p).unwrap().first_bad, None);
        let v = check(&p, &key);
        let (seq, why) = v.first_bad.unwrap();
        assert_eq!(seq, 3);
        assert!(why.contains("signature"), "{why}");
    }

    #[test]
    fn a_forgery_re_signed_with_another_key_fails_at_the_first_record_it_signed() {
        let (_dir, p, key, _) = signed_journal("resigned");
        let other =
            RobotKey::load_or_create(&p.parent().unwrap().join("../keys/other.key")).unwrap();
        forge(&p, 3, "UPDATE records SET payload = '{\"step\":\"localize\",\"translation_error_mm\":0.1}' WHERE seq = 3", Some(&other));
        assert_eq!(check(&p, &key).first_bad.map(|b| b.0), Some(3));
        // All of it re-signed: the very first record is not the robot's.
        forge(&p, 1, "SELECT 1", Some(&other));
        assert_eq!(check(&p, &key).first_bad.map(|b| b.0), Some(1));
        assert_eq!(
            check(&p, &other).first_bad,
            None,
            "it is other's journal now"
        );
    }

    #[test]
    fn an_evidence_file_swapped_along_with_its_hash_fails_at_its_record() {
        let (_dir, p, key, recs) = signed_journal("evidence-swap");
        let old = &recs[1].evidence[0];
        let bytes = b"another depth frame";
        let sha = sha256_hex(bytes);
        let ev_dir = p.parent().unwrap().join("evidence");
        std::fs::write(ev_dir.join(format!("{sha}.pcd")), bytes).unwrap();
        std::fs::remove_file(ev_dir.join(&old.file)).unwrap();
        let list = serde_json::to_string(&vec![EvidenceRef {
            sha256: sha.clone(),
            file: format!("{sha}.pcd"),
            role: old.role.clone(),
        }])
        .unwrap();
        forge(
            &p,
            2,
            &format!("UPDATE records SET evidence = '{list}' WHERE seq = 2"),
            None,
        );
        assert_eq!(
            verify(&p).unwrap().first_bad,
            None,
            "the unkeyed chain is fooled"
        );
        assert_eq!(check(&p, &key).first_bad.map(|b| b.0), Some(2));
    }

    #[test]
    fn records_cut_off_the_end_are_found_by_the_head_hash() {
        let (_dir, p, key, recs) = signed_journal("tail-cut");
        let head = recs.last().unwrap().hash.clone();
        let c = Connection::open(&p).unwrap();
        c.execute_batch(
            "DROP TRIGGER records_append_only_delete; DELETE FROM records WHERE seq >= 4;",
        )
        .unwrap();
        let public = key.public();
        let v = verify_with(
            &p,
            &VerifyOptions {
                key: Some(&public),
                head: Some(&head),
            },
        )
        .unwrap();
        let (seq, why) = v.first_bad.unwrap();
        assert_eq!(seq, 4, "{why}");
        assert!(why.contains("cut off"), "{why}");
        // Without the head the order shows as not finished.
        let v = check(&p, &key);
        assert_eq!(
            (v.first_bad, v.unfinished_orders),
            (None, vec!["K1".to_string()])
        );
    }

    #[test]
    fn an_old_unsigned_journal_verifies_as_unsigned_and_goes_on_signed() {
        let d_dir = tmpdir("old-unsigned");
        let d = d_dir.path();
        let p = d.join("journal.sqlite");
        // The schema and records of a journal from before signing.
        let c = Connection::open(&p).unwrap();
        c.execute_batch(&SCHEMA.replace(",\n    signature TEXT", ""))
            .unwrap();
        let mut prev = GENESIS.to_string();
        for seq in 1..=3i64 {
            let (ts, payload) = ("2026-01-01T00:00:00Z", "{\"x\":1}");
            let h = record_hash(
                &prev,
                seq,
                ts,
                "spot-01",
                Some("K1"),
                Some(1),
                "step",
                payload,
                "[]",
            );
            c.execute(
                "INSERT INTO records (seq, ts_utc, robot_id, order_id, line, kind, payload, evidence, prev_hash, hash) VALUES (?1, ?2, 'spot-01', 'K1', 1, 'step', ?3, '[]', ?4, ?5)",
                params![seq, ts, payload, prev, h],
            )
            .unwrap();
            prev = h;
        }
        drop(c);
        let key = RobotKey::load_or_create(&d.join("keys").join("robot.key")).unwrap();
        let v = check(&p, &key);
        assert_eq!((v.first_bad, v.signed, v.unsigned), (None, 0, 3));
        assert_eq!(read(&p, None).unwrap()[0].signature, None);
        // Continued by a signing robot: the old records stay unsigned, the new ones are signed.
        let mut j = Journal::open(&p, "spot-01").unwrap();
        j.sign_with(RobotKey::load(key.path()).unwrap());
        j.append(rec("step", Some(2))).unwrap();
        let v = check(&p, &key);
        assert_eq!((v.first_bad, v.signed, v.unsigned), (None, 1, 3));
        // But an unsigned record after signed ones is bad.
        let mut j = Journal::open(&p, "spot-01").unwrap();
        j.append(rec("step", Some(3))).unwrap();
        assert_eq!(check(&p, &key).first_bad.map(|b| b.0), Some(5));
    }
}
