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

use rusqlite::{params, Connection, OptionalExtension};
use serde::Serialize;
use serde_json::Value;
use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The previous-hash of the first record.
pub const GENESIS: &str = "0000000000000000000000000000000000000000000000000000000000000000";

/// A journal failure, naming the file.
#[derive(Debug)]
pub struct JournalError(pub String);

impl std::fmt::Display for JournalError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for JournalError {}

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
    hash TEXT NOT NULL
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
        let e = |m: String| JournalError(format!("{}: {m}", path.display()));
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|x| e(x.to_string()))?;
        }
        let conn = Connection::open(path).map_err(|x| e(x.to_string()))?;
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(|x| e(x.to_string()))?;
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(|x| e(x.to_string()))?;
        conn.execute_batch(SCHEMA)
            .map_err(|x| e(format!("not a kitpick journal or unwritable: {x}")))?;
        let last = conn
            .query_row(
                "SELECT seq, hash FROM records ORDER BY seq DESC LIMIT 1",
                [],
                |r| Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?)),
            )
            .optional()
            .map_err(|x| e(x.to_string()))?;
        let evidence_dir = path.parent().unwrap_or(Path::new(".")).join("evidence");
        std::fs::create_dir_all(&evidence_dir).map_err(|x| e(format!("evidence folder: {x}")))?;
        Ok(Self {
            conn,
            path: path.to_path_buf(),
            evidence_dir,
            robot_id: robot_id.to_string(),
            last,
        })
    }

    /// The evidence folder.
    pub fn evidence_dir(&self) -> &Path {
        &self.evidence_dir
    }

    /// Stores evidence bytes as `<sha256>.<ext>` (written to a temporary
    /// name, synced, then renamed, so a file under its final name is always complete).
    pub fn store_evidence(
        &self,
        bytes: &[u8],
        ext: &str,
        role: &str,
    ) -> Result<EvidenceRef, JournalError> {
        let sha = sha256_hex(bytes);
        let file = format!("{sha}.{ext}");
        let dest = self.evidence_dir.join(&file);
        if !dest.exists() {
            let tmp = self.evidence_dir.join(format!(".{file}.tmp"));
            let write = || -> std::io::Result<()> {
                let mut f = std::fs::File::create(&tmp)?;
                f.write_all(bytes)?;
                f.sync_all()?;
                std::fs::rename(&tmp, &dest)
            };
            write().map_err(|x| JournalError(format!("{}: {x}", dest.display())))?;
        }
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
        let ts = humantime::format_rfc3339_micros(std::time::SystemTime::now()).to_string();
        let payload = serde_json::to_string(&r.payload).map_err(|x| JournalError(x.to_string()))?;
        let evidence =
            serde_json::to_string(&r.evidence).map_err(|x| JournalError(x.to_string()))?;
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
        self.conn
            .execute(
                "INSERT INTO records (seq, ts_utc, robot_id, order_id, line, kind, payload, evidence, prev_hash, hash) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
                params![seq, ts, self.robot_id, r.order_id, r.line, r.kind, payload, evidence, prev, hash],
            )
            .map_err(|x| JournalError(format!("{}: cannot append: {x}", self.path.display())))?;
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
            return Err(JournalError("a correction needs a reason".into()));
        }
        let target = self
            .records(None)?
            .into_iter()
            .find(|r| r.seq == seq)
            .ok_or_else(|| {
                JournalError(format!(
                    "{}: no record {seq} to correct",
                    self.path.display()
                ))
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
        read_records(&self.conn, order)
            .map_err(|x| JournalError(format!("{}: {x}", self.path.display())))
    }
}

fn read_records(conn: &Connection, order: Option<&str>) -> rusqlite::Result<Vec<Record>> {
    let mut st = conn.prepare("SELECT seq, ts_utc, robot_id, order_id, line, kind, payload, evidence, prev_hash, hash FROM records WHERE (?1 IS NULL OR order_id = ?1) ORDER BY seq")?;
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
        })
    })?;
    rows.collect()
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
}

/// Checks the hash chain, the sequence and every evidence file's hash.
pub fn verify(path: &Path) -> Result<VerifyReport, JournalError> {
    let e = |m: String| JournalError(format!("{}: {m}", path.display()));
    if !path.is_file() {
        return Err(e("no such journal file".into()));
    }
    let conn = Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
        .map_err(|x| e(x.to_string()))?;
    let mut st = conn
        .prepare("SELECT seq, ts_utc, robot_id, order_id, line, kind, payload, evidence, prev_hash, hash FROM records ORDER BY seq")
        .map_err(|x| e(format!("not a kitpick journal: {x}")))?;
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
    );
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
            ))
        })
        .and_then(|it| it.collect())
        .map_err(|x| e(x.to_string()))?;
    let evidence_dir = path.parent().unwrap_or(Path::new(".")).join("evidence");
    let mut prev = GENESIS.to_string();
    let mut files = 0;
    for (k, (seq, ts, robot, order, line, kind, payload, evidence, prev_hash, hash)) in
        rows.iter().enumerate()
    {
        let bad = |why: String, files: usize| {
            Ok(VerifyReport {
                records: k,
                evidence_files: files,
                first_bad: Some((*seq, why)),
            })
        };
        if *seq != k as i64 + 1 {
            return bad(
                format!("sequence gap: expected record {}, found {seq}", k + 1),
                files,
            );
        }
        if *prev_hash != prev {
            return bad(
                "its previous-hash does not match the record before it".into(),
                files,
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
                "its content does not match its hash (changed after writing)".into(),
                files,
            );
        }
        let refs: Vec<EvidenceRef> = match serde_json::from_str(evidence) {
            Ok(r) => r,
            Err(x) => return bad(format!("unreadable evidence list: {x}"), files),
        };
        for r in refs {
            match std::fs::read(evidence_dir.join(&r.file)) {
                Ok(bytes) if sha256_hex(&bytes) == r.sha256 => files += 1,
                Ok(_) => {
                    return bad(
                        format!("evidence {} does not match its SHA-256", r.file),
                        files,
                    )
                }
                Err(x) => return bad(format!("evidence {} is missing: {x}", r.file), files),
            }
        }
        prev = hash.clone();
    }
    Ok(VerifyReport {
        records: rows.len(),
        evidence_files: files,
        first_bad: None,
    })
}

/// Reads all records of a journal file (read-only).
pub fn read(path: &Path, order: Option<&str>) -> Result<Vec<Record>, JournalError> {
    let e = |m: String| JournalError(format!("{}: {m}", path.display()));
    if !path.is_file() {
        return Err(e("no such journal file".into()));
    }
    let conn = Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
        .map_err(|x| e(x.to_string()))?;
    read_records(&conn, order).map_err(|x| e(format!("not a kitpick journal: {x}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmpdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("kitpick-journal-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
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
        let d = tmpdir("chain");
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
            v,
            VerifyReport {
                records: 3,
                evidence_files: 1,
                first_bad: None
            }
        );
        assert_eq!(j.records(Some("K1")).unwrap().len(), 3);
        assert_eq!(j.records(Some("other")).unwrap().len(), 0);
    }

    #[test]
    fn corrections_are_new_records_with_a_reason() {
        let d = tmpdir("correct");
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
        let d = tmpdir("append-only");
        let p = d.join("journal.sqlite");
        let mut j = Journal::open(&p, "spot-01").unwrap();
        j.append(rec("step", Some(1))).unwrap();
        let c = Connection::open(&p).unwrap();
        assert!(c.execute("UPDATE records SET kind = 'x'", []).is_err());
        assert!(c.execute("DELETE FROM records", []).is_err());
    }

    #[test]
    fn tampering_is_found_at_the_first_bad_record() {
        let d = tmpdir("tamper");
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
        let d2 = tmpdir("tamper2");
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
}
