//! One-page HTML report of a kit from its journal: the order, a ✓/✗ per
//! container, retries, safety stops, localization errors against the
//! simulator's ground truth, and the evidence pictures.

use kitpick_mission::event::events;
use kitpick_mission::{Event, LineOutcome, TimedEvent};
use std::fmt::Write;
use std::path::Path;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Writes `path` (evidence pictures are referenced as `evidence/<file>`).
pub fn write_kit_report(
    path: &Path,
    order_id: &str,
    records: &[kitpick_journal::Record],
    lines: &[LineOutcome],
) -> Result<(), String> {
    let mut h = String::new();
    let ok = lines.iter().filter(|l| l.ok).count();
    let events: Vec<(&kitpick_journal::Record, TimedEvent)> = events(records).collect();
    // Protective stops: when (UTC, robot time) and why.
    let stops: Vec<(&str, f64, &str)> = events
        .iter()
        .filter_map(|(r, e)| match &e.event {
            Event::SafetyStop { reason, .. } => Some((
                r.ts_utc.as_str(),
                e.robot_time_s.unwrap_or(0.0),
                reason.as_str(),
            )),
            _ => None,
        })
        .collect();
    let _ = write!(
        h,
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>kitpick kit {id}</title><style>
body{{font-family:sans-serif;margin:2em;max-width:70em}} table{{border-collapse:collapse}} td,th{{border:1px solid #ccc;padding:4px 8px;text-align:left}}
.ok{{color:#080;font-weight:bold}} .bad{{color:#b00;font-weight:bold}} img{{height:120px;margin:2px;border:1px solid #ddd}}</style></head><body>
<h1>Kit {id}</h1><p>{ok} of {n} containers placed · {retries} retries · {s} safety stops · {recs} journal records (verify with <code>kitpick journal verify journal.sqlite</code>)</p>
<table><tr><th>line</th><th>container</th><th></th><th>failed step / reason</th><th>retries</th><th>safety stops</th><th>localization error</th><th>grasp force</th><th>time</th></tr>",
        id = esc(order_id),
        n = lines.len(),
        retries = lines.iter().map(|l| l.retries).sum::<u32>(),
        s = stops.len(),
        recs = records.len()
    );
    for l in lines {
        let err = match (l.translation_error_mm, l.orientation_error_deg) {
            (Some(t), Some(r)) => format!("{t:.2} mm / {r:.2}°"),
            _ => "–".into(),
        };
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td class=\"{}\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.0} s</td></tr>",
            l.line,
            esc(&l.label),
            if l.ok { "ok" } else { "bad" },
            if l.ok { "✓" } else { "✗" },
            esc(&match (&l.failed_step, &l.reason) {
                (Some(s), Some(r)) => format!("{s}: {r}"),
                _ => l.failures.iter().map(|(s, r)| format!("{s}: {r} (retried)")).collect::<Vec<_>>().join(", "),
            }),
            l.retries,
            l.safety_stops,
            err,
            l.grasp_force.map(|f| format!("{f:.0} N")).unwrap_or("–".into()),
            l.duration_s
        );
    }
    h.push_str("</table>");
    // What an auditor needs to check the journal: the key it is signed with
    // and the hash of its last record (records cut off after it are found).
    let key = events.iter().find_map(|(_, e)| match &e.event {
        Event::OrderReceived(o) => o.signing_key.as_ref(),
        _ => None,
    });
    let _ = match key {
        Some(k) => write!(
            h,
            "<p>Records signed (Ed25519) by the robot key <b>{}</b> (public key <code>{}</code>).</p>",
            esc(&k.fingerprint),
            esc(&k.public_key)
        ),
        None => write!(h, "<p>Records <b>not signed</b>.</p>"),
    };
    if let Some(last) = records.last() {
        let _ = write!(
            h,
            "<p>Journal head: record {} ({}), hash <code>{}</code> — <code>kitpick journal verify journal.sqlite --head {}</code></p>",
            last.seq,
            esc(&last.kind),
            esc(&last.hash),
            esc(&last.hash)
        );
    }
    if !stops.is_empty() {
        h.push_str("<h2>Safety stops</h2><ul>");
        for (ts, t, reason) in &stops {
            let _ = write!(
                h,
                "<li>{} (robot time {t:.1} s): {}</li>",
                esc(ts),
                esc(reason)
            );
        }
        h.push_str("</ul>");
    }
    h.push_str("<h2>Evidence</h2>");
    for l in lines {
        let _ = write!(h, "<h3>line {} — {}</h3>", l.line, esc(&l.label));
        for f in l.evidence.iter().filter(|f| f.ends_with(".png")) {
            let _ = write!(
                h,
                "<a href=\"evidence/{f}\"><img src=\"evidence/{f}\" alt=\"{f}\"></a>"
            );
        }
    }
    h.push_str("</body></html>\n");
    std::fs::write(path, h).map_err(|e| format!("{}: {e}", path.display()))
}
