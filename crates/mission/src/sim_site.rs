//! The site map of a simulated warehouse: what the robot is given of the
//! simulator's world (its layout from the scenario, not the seeded container
//! placements it must perceive). Built with the `sim` feature.

use crate::site::{SiteContainer, SiteMap, SiteRack, SiteTrolley};
use kitpick_geometry::{layout, yaw_of};
use kitpick_sim::World;

/// The site map the robot is given: the scenario's layout (not the seeded
/// container placements, which it must perceive).
pub fn site_from_world(world: &World) -> SiteMap {
    let sc = &world.scenario;
    let racks = sc
        .racks
        .iter()
        .zip(&world.racks)
        .map(|(spec, r)| {
            let s = spec.get_ref();
            let t = r.t_world_rack.translation.vector;
            let yaw = yaw_of(&r.t_world_rack);
            SiteRack {
                id: s.id.clone(),
                marker_id: s.marker_id,
                marker_size: s.marker_size,
                pose: [t.x, t.y, yaw],
                board_heights: s.board_heights.clone(),
                columns: s.columns,
                location_width: s.location_width,
                location_marker_size: s.location_marker_size,
                first_location_marker_id: s.first_location_marker_id,
            }
        })
        .collect();
    let containers = sc
        .racks
        .iter()
        .flat_map(|r| {
            let r = r.get_ref();
            r.containers.iter().map(move |c| {
                let c = c.get_ref();
                SiteContainer {
                    label: c.label.clone(),
                    rack: r.id.clone(),
                    row: c.row,
                    column: c.column,
                    size: c.size,
                }
            })
        })
        .collect();
    let t = sc.trolley.get_ref();
    let tp = world.trolley.t_world_trolley.translation.vector;
    let mut slots = Vec::new();
    for row in 1..=t.rows {
        for column in 1..=t.columns {
            slots.push(layout::slot_xy(
                t.rows,
                t.columns,
                t.slot_pitch,
                t.size[1],
                row,
                column,
            ));
        }
    }
    SiteMap {
        dictionary: sc.dictionary.get_ref().clone(),
        floor: sc.floor.size,
        racks,
        trolley: SiteTrolley {
            id: t.id.clone(),
            marker_id: t.marker_id,
            marker_size: t.marker_size,
            pose: [tp.x, tp.y, yaw_of(&world.trolley.t_world_trolley)],
            top_height: t.top_height,
            rows: t.rows,
            columns: t.columns,
            slots,
            reject_slot: t.reject_slot,
            size: Some(t.size),
        },
        containers,
        footprints: world.footprints.clone(),
    }
}
