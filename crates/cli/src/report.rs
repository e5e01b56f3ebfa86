//! One-page HTML report of a kit from its journal: the order, a ✓/✗ per
//! container, retries, safety stops, localization errors against the
//! simulator's ground truth, the robot's route on the site map, and every
//! evidence picture captioned with its step, role, marker and robot time.

use kitpick_mission::event::events;
use kitpick_mission::{Event, LineOutcome, SiteMap, StepDetail, TimedEvent};
use kitpick_report::{route_svg, Cell, Page, RouteMark};
use std::path::Path;

/// The marker a record is about, when it is about one.
fn marker_of(e: &Event) -> Option<u32> {
    match e {
        Event::Step(s) => match &s.detail {
            StepDetail::NavigateRackMarkerSeen(m) | StepDetail::NavigateTrolleyMarkerSeen(m) => {
                Some(m.marker_id)
            }
            StepDetail::NavigateRack(m) | StepDetail::NavigateTrolley(m) => Some(m.marker_id),
            StepDetail::Overview {
                location_marker_id, ..
            }
            | StepDetail::AlignLocation {
                location_marker_id, ..
            } => Some(*location_marker_id),
            StepDetail::Place(p) => p.trolley_marker_id,
            _ => None,
        },
        _ => None,
    }
}

/// What a record is called in a caption: its step, or its kind.
fn step_of(r: &kitpick_journal::Record, e: &Event) -> String {
    e.headline()
        .step
        .map(str::to_string)
        .unwrap_or_else(|| r.kind.clone())
}

/// The kit report's page (evidence pictures are referenced as
/// `evidence/<file>`); with the site, the robot's route is drawn on its map.
pub fn kit_report(
    order_id: &str,
    records: &[kitpick_journal::Record],
    lines: &[LineOutcome],
    site: Option<&SiteMap>,
) -> String {
    let ok = lines.iter().filter(|l| l.ok).count();
    let events: Vec<(&kitpick_journal::Record, TimedEvent)> = events(records).collect();
    // Protective stops: when (UTC, robot time) and why.
    let stops: Vec<String> = events
        .iter()
        .filter_map(|(r, e)| match &e.event {
            Event::SafetyStop { reason, .. } => Some(format!(
                "{} (robot time {:.1} s): {reason}",
                r.ts_utc,
                e.robot_time_s.unwrap_or(0.0)
            )),
            _ => None,
        })
        .collect();
    let mut p = Page::new(&format!("Kit {order_id}"));
    p.paragraph_code(
        &format!(
            "{ok} of {} containers placed · {} retries · {} safety stops · {} journal records; verify with",
            lines.len(),
            lines.iter().map(|l| l.retries).sum::<u32>(),
            stops.len(),
            records.len()
        ),
        "kitpick journal verify journal.sqlite",
    );
    let rows: Vec<Vec<Cell>> = lines
        .iter()
        .map(|l| {
            let why = match (&l.failed_step, &l.reason) {
                (Some(s), Some(r)) => format!("{s}: {r}"),
                _ => l
                    .failures
                    .iter()
                    .map(|(s, r)| format!("{s}: {r} (retried)"))
                    .collect::<Vec<_>>()
                    .join(", "),
            };
            vec![
                l.line.to_string().into(),
                l.label.clone().into(),
                Cell::check(l.ok),
                why.into(),
                l.returned.map(|r| r.code()).unwrap_or_default().into(),
                l.retries.to_string().into(),
                l.safety_stops.to_string().into(),
                match (l.translation_error_mm, l.orientation_error_deg) {
                    (Some(t), Some(r)) => format!("{t:.2} mm / {r:.2}°"),
                    _ => "–".into(),
                }
                .into(),
                l.grasp_force
                    .map(|f| format!("{f:.0} N"))
                    .unwrap_or("–".into())
                    .into(),
                format!("{:.0} s", l.duration_s).into(),
            ]
        })
        .collect();
    p.table(
        &[
            "line",
            "container",
            "",
            "failed step / reason",
            "held container put",
            "retries",
            "safety stops",
            "localization error",
            "grasp force",
            "time",
        ],
        &rows,
    );
    // What an auditor needs to check the journal: the key it is signed with
    // and the hash of its last record (records cut off after it are found).
    let key = events.iter().find_map(|(_, e)| match &e.event {
        Event::OrderReceived(o) => o.signing_key.as_ref(),
        _ => None,
    });
    match key {
        Some(k) => p.paragraph_code(
            &format!(
                "Records signed (Ed25519) by the robot key {}; public key",
                k.fingerprint
            ),
            &k.public_key,
        ),
        None => p.paragraph("Records not signed."),
    };
    if let Some(last) = records.last() {
        p.paragraph_code(
            &format!(
                "Journal head: record {} ({}), hash {}; check with",
                last.seq, last.kind, last.hash
            ),
            &format!("kitpick journal verify journal.sqlite --head {}", last.hash),
        );
    }
    if !stops.is_empty() {
        p.heading(2, "Safety stops").list(&stops);
    }
    if let Some(site) = site {
        // The base's odometry at each record (the site frame is the odometry frame at the start).
        let route: Vec<[f64; 2]> = events
            .iter()
            .filter_map(|(_, e)| e.base_odom.map(|b| [b[0], b[1]]))
            .collect();
        let marks: Vec<RouteMark> = events
            .iter()
            .filter(|(_, e)| matches!(e.event, Event::Step(_) | Event::SafetyStop { .. }))
            .filter_map(|(r, e)| {
                e.base_odom.map(|b| RouteMark {
                    position: [b[0], b[1]],
                    label: format!(
                        "line {}: {} at {:.1} s",
                        r.line.unwrap_or(0),
                        step_of(r, &e.event),
                        e.robot_time_s.unwrap_or(0.0)
                    ),
                })
            })
            .collect();
        if route.len() > 1 {
            p.heading(2, "Route (odometry, on the site map)")
                .svg(&route_svg(
                    site.floor,
                    &site.footprints,
                    &route,
                    &marks,
                    70.0,
                ));
        }
    }
    p.heading(2, "Evidence");
    for l in lines {
        p.heading(3, &format!("line {} — {}", l.line, l.label));
        for (r, e) in events.iter().filter(|(r, _)| r.line == Some(l.line)) {
            for ev in r.evidence.iter().filter(|f| f.file.ends_with(".png")) {
                let mut caption = format!("{} · {}", step_of(r, &e.event), ev.role);
                if let Some(m) = marker_of(&e.event) {
                    caption += &format!(" · marker {m}");
                }
                if let Some(t) = e.robot_time_s {
                    caption += &format!(" · robot time {t:.1} s");
                }
                p.figure(&format!("evidence/{}", ev.file), &caption);
            }
        }
    }
    p.finish()
}

/// Writes the kit report to `path`.
pub fn write_kit_report(
    path: &Path,
    order_id: &str,
    records: &[kitpick_journal::Record],
    lines: &[LineOutcome],
    site: Option<&SiteMap>,
) -> std::io::Result<()> {
    std::fs::write(path, kit_report(order_id, records, lines, site))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_and_failure_texts_are_escaped() {
        let mut l = LineOutcome::new(1, "<script>alert(1)</script>");
        l.failures.push((
            kitpick_mission::Step::Pick,
            kitpick_mission::Reason::GraspWeak,
        ));
        let html = kit_report("<script>x</script>", &[], &[l], None);
        assert!(!html.contains("<script>"), "{html}");
        assert!(
            html.contains("&lt;script&gt;alert(1)&lt;/script&gt;"),
            "{html}"
        );
    }
}
