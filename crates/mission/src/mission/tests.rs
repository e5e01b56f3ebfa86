//! Each behaviour against the simulator driver: its success, checked
//! against the simulator's ground truth, and its failure reasons.

use super::*;
use crate::sim_site::site_from_world;
use kitpick_safety::{DepthPersonDetector, SafetyConfig};
use kitpick_sim::world::ContainerState;
use kitpick_sim::{Scenario, SimDriver, World};

struct Fixture {
    driver: SimDriver,
    site: SiteMap,
    order: Order,
}

/// The default warehouse (seed 1) with faults set by `faults`.
fn fixture(faults: impl FnOnce(&mut SimDriver, &SiteMap, &Order)) -> Fixture {
    let world = World::new(&Scenario::default_scenario(), 1);
    let site = site_from_world(&world);
    let order = Order::default_for(&site, "T-1");
    let mut driver = SimDriver::new(world, 1);
    faults(&mut driver, &site, &order);
    driver.apply_faults();
    Fixture {
        driver,
        site,
        order,
    }
}

fn no_faults(_: &mut SimDriver, _: &SiteMap, _: &Order) {}

fn mission(f: &mut Fixture) -> Mission<'_> {
    mission_with(f, MissionConfig::default())
}

fn mission_with(f: &mut Fixture, cfg: MissionConfig) -> Mission<'_> {
    let safety = SafetyMonitor::new(
        SafetyConfig::default(),
        Box::new(DepthPersonDetector::default()),
    );
    Mission::new(&mut f.driver, &f.site, cfg, None, safety).unwrap()
}

/// The mission settings without the fallbacks for unread markers.
fn markers_only() -> MissionConfig {
    let mut cfg = MissionConfig::default();
    cfg.behaviour.rack_from_location_markers = false;
    cfg.behaviour.location_from_layout = false;
    cfg.behaviour.trolley_from_depth = false;
    cfg
}

/// A marker's true pose in the odometry frame.
fn marker_in_odom(f: &Fixture, id: u32) -> Vec3 {
    let m = f.driver.world.markers.iter().find(|m| m.id == id).unwrap();
    let t_odom_world = f.driver.robot.t_odom_base * f.driver.robot.t_world_base.inverse();
    (t_odom_world * m.t_world_marker).translation.vector
}

fn failure<T: std::fmt::Debug>(r: Result<T, StepError>) -> Failure {
    match r {
        Err(StepError::Failed(f)) => f,
        other => panic!("expected an objective failure, got {other:?}"),
    }
}

#[test]
fn navigate_marker_settles_head_on_at_the_stand_off_or_reports_the_marker_not_found() {
    let mut f = fixture(no_faults);
    let line = f.order.lines[0].clone();
    let site = f.site.clone();
    let rack = site.rack(&line.rack).unwrap();
    let fix = mission(&mut f).reach_rack(rack).unwrap();
    // In the world: the rack marker straight ahead at the stand-off.
    let m = f
        .driver
        .world
        .markers
        .iter()
        .find(|m| m.id == rack.marker_id)
        .unwrap();
    let in_base = f.driver.robot.t_world_base.inverse() * m.t_world_marker;
    let p = in_base.translation.vector;
    assert!(
        (p.x.hypot(p.y) - 1.0).abs() < 0.03 && p.y.abs() < 0.03,
        "{p:?}"
    );
    // And the marker's estimate agrees with the truth (odometry frame).
    let t_odom_world = f.driver.robot.t_odom_base * f.driver.robot.t_world_base.inverse();
    let truth = (t_odom_world * m.t_world_marker).translation.vector;
    assert!(
        (fix.pos - truth).norm() < 0.02,
        "{:?} vs {truth:?}",
        fix.pos
    );

    // The rack marker unread: the rack is found from its location markers,
    // as well as from its own marker; without that fallback, not at all.
    let hide_rack = |d: &mut SimDriver, site: &SiteMap, _: &Order| {
        d.faults
            .hidden_markers
            .push((site.racks[0].marker_id, 1000));
    };
    let mut f = fixture(hide_rack);
    let fix = mission(&mut f).reach_rack(rack).unwrap();
    let truth = marker_in_odom(&f, rack.marker_id);
    let (dxy, dz) = ((fix.pos - truth).xy().norm(), fix.pos.z - truth.z);
    assert!(
        dxy < 0.02,
        "rack frame from its location markers {dxy} m off"
    );
    assert!(dz.abs() < 0.6, "{dz}");
    let e = failure(mission_with(&mut fixture(hide_rack), markers_only()).reach_rack(rack));
    assert_eq!(
        (e.step, e.reason),
        (Step::NavigateRack, Reason::MarkerNotFound)
    );
    let mut f = fixture(|d, site, _| {
        let r = &site.racks[0];
        let locations = r.first_location_marker_id..=r.location_marker(r.rows(), r.columns);
        for id in locations.chain([r.marker_id]) {
            d.faults.hidden_markers.push((id, 1000));
        }
    });
    let e = failure(mission(&mut f).reach_rack(rack));
    assert_eq!(
        (e.step, e.reason),
        (Step::NavigateRack, Reason::MarkerNotFound)
    );
}

#[test]
fn align_puts_the_hand_camera_in_front_of_the_location_or_reports_its_marker_not_found() {
    let mut f = fixture(no_faults);
    let line = f.order.lines[0].clone();
    let site = f.site.clone();
    let rack = site.rack(&line.rack).unwrap();
    let mut m = mission(&mut f);
    let rack_fix = m.reach_rack(rack).unwrap();
    let loc = m
        .align_location(rack, &rack_fix, line.row, line.column)
        .unwrap();
    let id = rack.location_marker(line.row, line.column);
    drop(m);
    let truth = f.driver.world.markers.iter().find(|m| m.id == id).unwrap();
    let odom_err =
        (f.driver.robot.t_odom_base * f.driver.robot.t_world_base.inverse()) * truth.t_world_marker;
    assert!(
        (odom_err.translation.vector - loc.pos).norm() < 0.01,
        "location marker found within 1 cm"
    );

    // The location marker unread: the location is where the rack's frame
    // and the layout put it (and the record says so); without that
    // fallback, the alignment fails.
    let hide_location = |d: &mut SimDriver, site: &SiteMap, order: &Order| {
        let l = &order.lines[0];
        let id = site.rack(&l.rack).unwrap().location_marker(l.row, l.column);
        d.faults.hidden_markers.push((id, 50));
    };
    let mut f = fixture(hide_location);
    let mut m = mission(&mut f);
    let rack_fix = m.reach_rack(rack).unwrap();
    let loc = m
        .align_location(rack, &rack_fix, line.row, line.column)
        .unwrap();
    drop(m);
    let truth = marker_in_odom(&f, id);
    let dxy = (loc.pos - truth).xy().norm();
    assert!(dxy < 0.015, "location from the layout {dxy} m off");
    let mut f = fixture(hide_location);
    let mut m = mission_with(&mut f, markers_only());
    let rack_fix = m.reach_rack(rack).unwrap();
    let e = failure(m.align_location(rack, &rack_fix, line.row, line.column));
    assert_eq!(
        (e.step, e.reason),
        (Step::AlignLocation, Reason::LocationMarkerNotFound)
    );
}

#[test]
fn localize_finds_the_grasp_within_millimetres_or_reports_a_broken_frame() {
    let mut f = fixture(no_faults);
    let line = f.order.lines[0].clone();
    let site = f.site.clone();
    let rack = site.rack(&line.rack).unwrap();
    let size = expected_size(&site, &line);
    let mut m = mission(&mut f);
    let rack_fix = m.reach_rack(rack).unwrap();
    let (_, te, re) = m
        .align_and_localize(rack, &rack_fix, &line, size, 0)
        .unwrap();
    assert!(te < 0.005 && re < 0.5f64.to_radians(), "{te} m, {re} rad");

    let mut f = fixture(|d, _, _| d.faults.corrupt_hand_depth = 1);
    let mut m = mission(&mut f);
    let rack_fix = m.reach_rack(rack).unwrap();
    let e = failure(m.align_and_localize(rack, &rack_fix, &line, size, 0));
    assert_eq!(
        (e.step, e.reason),
        (Step::Localize, Reason::LocalizationFailed)
    );
    // The retry (attempt 1) looks down from above the front's top edge,
    // farther back, gets a good frame and measures as well.
    let (_, te, re) = m
        .align_and_localize(rack, &rack_fix, &line, size, 1)
        .unwrap();
    assert!(te < 0.005 && re < 0.5f64.to_radians(), "{te} m, {re} rad");
    drop(m);
    let r = &f.driver.robot;
    let cam = r.camera("hand_depth").unwrap();
    let t_world_camera = r.t_world_camera(cam);
    let c = f.driver.world.container_by_label(&line.container).unwrap();
    let top = f.driver.world.t_world_container(c).translation.z + size[2] / 2.0;
    let z = t_world_camera.translation.z;
    let down = (t_world_camera.rotation * Vec3::z()).z;
    assert!(
        z > top + 0.06 && down < -0.2,
        "camera {z} m high (top {top}), looking {down}"
    );
}

/// Line 1 of `f`'s order driven to its localization: the mission, the
/// line, the registered size and the grasp found (base frame).
fn localize_line_one(f: &mut Fixture) -> (Mission<'_>, OrderLine, [f64; 3], Pose) {
    let line = f.order.lines[0].clone();
    let site = f.site.clone();
    let rack = site.rack(&line.rack).unwrap();
    let size = expected_size(&site, &line);
    let mut m = mission(f);
    m.carrying = Some(size);
    let rack_fix = m.reach_rack(rack).unwrap();
    let (g, _, _) = m
        .align_and_localize(rack, &rack_fix, &line, size, 0)
        .unwrap();
    (m, line, size, g)
}

#[test]
fn pick_holds_the_container_with_its_force_or_reports_the_slip() {
    let mut f = fixture(no_faults);
    let (mut m, line, size, g) = localize_line_one(&mut f);
    let force = m.pick(&g).unwrap();
    assert!(force >= 0.8 * 40.0, "{force} N");
    drop(m);
    let c = f.driver.world.container_by_label(&line.container).unwrap();
    assert_eq!(f.driver.world.containers[c].state, ContainerState::Held);

    let mut f = fixture(|d, _, _| d.robot.inject_slip = true);
    let site = f.site.clone();
    let rack = site.rack(&line.rack).unwrap();
    let mut m = mission(&mut f);
    let rack_fix = m.reach_rack(rack).unwrap();
    let (g, _, _) = m
        .align_and_localize(rack, &rack_fix, &line, size, 0)
        .unwrap();
    let e = failure(m.pick(&g));
    assert_eq!(e.step, Step::Pick);
    assert!(
        matches!(e.reason, Reason::GraspWeak | Reason::GraspSlipped),
        "{e:?}"
    );
    assert!(!m.robot.gripper().holding, "the gripper is opened again");
}

#[test]
fn place_puts_the_container_on_its_slot_or_reports_it_lost() {
    let mut f = fixture(no_faults);
    let (mut m, line, size, g) = localize_line_one(&mut f);
    m.pick(&g).unwrap();
    m.place(line.slot, size).unwrap();
    drop(m);
    let off = off_slot(&f.driver.world, &line.container, line.slot);
    eprintln!(
        "placed from the marker {:.1} mm off its slot's centre",
        off * 1e3
    );
    assert!(off < 0.03, "{off}");

    // Nothing in the gripper at the trolley.
    let mut f = fixture(no_faults);
    let e = failure(mission(&mut f).place(line.slot, size));
    assert_eq!((e.step, e.reason), (Step::Place, Reason::ContainerLost));
}

/// Horizontal distance of a container from the centre of trolley slot `slot`.
fn off_slot(w: &World, label: &str, slot: [usize; 2]) -> f64 {
    let c = w.container_by_label(label).unwrap();
    let s = w
        .trolley
        .slots
        .iter()
        .find(|s| s.row == slot[0] && s.column == slot[1])
        .unwrap();
    let d = w.t_world_container(c).translation.vector - s.t_world_slot.translation.vector;
    d.x.hypot(d.y)
}

/// The default warehouse with a wider trolley that has a reject slot beside its slot grid.
fn reject_slot_fixture() -> Fixture {
    let text = kitpick_sim::DEFAULT_SCENARIO.replace(
        "size = [0.90, 0.60]",
        "size = [1.40, 0.60]\nreject_slot = [0.56, 0.30]",
    );
    let world = World::new(&Scenario::parse(&text).unwrap(), 1);
    let site = site_from_world(&world);
    assert_eq!(site.trolley.reject_slot, Some([0.56, 0.30]));
    let order = Order::default_for(&site, "T-1");
    Fixture {
        driver: SimDriver::new(world, 1),
        site,
        order,
    }
}

/// Horizontal distance and height difference of a container from a world pose.
fn offset(w: &World, label: &str, target: &Pose) -> (f64, f64) {
    let c = w.container_by_label(label).unwrap();
    let d = w.t_world_container(c).translation.vector - target.translation.vector;
    (d.x.hypot(d.y), d.z)
}

#[test]
fn a_slip_on_both_attempts_leaves_the_container_on_its_location() {
    let mut f = fixture(|d, _, _| d.faults.slip_grasps = 2);
    let line = f.order.lines[0].clone();
    let c = f.driver.world.container_by_label(&line.container).unwrap();
    let start = f.driver.world.t_world_container(c);
    let order = Order {
        lines: vec![line.clone()],
        ..f.order.clone()
    };
    let kit = mission(&mut f).run(&order, None).unwrap();
    let out = &kit.lines[0];
    assert!(!out.ok);
    assert_eq!(
        (out.failed_step, out.reason),
        (Some(Step::Pick), Some(Reason::GraspWeak))
    );
    assert_eq!(out.retries, 1, "both attempts slipped");
    assert!(!f.driver.robot.grip().holding);
    let (dxy, dz) = offset(&f.driver.world, &line.container, &start);
    assert!(dxy < 0.01 && dz.abs() < 0.005, "{dxy} {dz}");
}

#[test]
fn a_line_failing_with_the_container_held_puts_it_back_and_the_next_looks_at_the_trolley_first() {
    // The trolley marker is covered all along: the place fails twice after the pick.
    let mut f = fixture(|d, site, _| {
        d.faults
            .covered_markers
            .push((site.trolley.marker_id, 0.0, f64::INFINITY))
    });
    let lines = f.order.lines[..2].to_vec();
    let start = |f: &Fixture, label: &str| {
        let c = f.driver.world.container_by_label(label).unwrap();
        f.driver.world.t_world_container(c)
    };
    let starts = [
        start(&f, &lines[0].container),
        start(&f, &lines[1].container),
    ];
    let order = Order {
        lines: lines.clone(),
        ..f.order.clone()
    };
    // Not found from depth either.
    let kit = mission_with(&mut f, markers_only())
        .run(&order, None)
        .unwrap();
    let one = &kit.lines[0];
    assert!(!one.ok);
    assert_eq!(one.reason, Some(Reason::MarkerNotFound));
    assert_eq!(one.returned, Some(Reason::ReturnedToShelf));
    assert!(!f.driver.robot.grip().holding);
    // On its own board, where it stood (the rack marker's error, no more).
    let (dxy, dz) = offset(&f.driver.world, &lines[0].container, &starts[0]);
    assert!(dxy < 0.03 && dz.abs() < 0.005, "{dxy} {dz}");
    // Line 2 failed at the trolley without picking: its container never moved.
    let two = &kit.lines[1];
    assert_eq!(
        (two.failed_step, two.reason, two.returned),
        (
            Some(Step::NavigateTrolley),
            Some(Reason::MarkerNotFound),
            None
        )
    );
    assert_eq!(two.grasp_force, None);
    let (dxy, dz) = offset(&f.driver.world, &lines[1].container, &starts[1]);
    assert!(dxy == 0.0 && dz == 0.0, "{dxy} {dz}");
}

#[test]
fn a_trolley_whose_marker_is_not_read_is_found_from_depth_and_the_container_placed_on_its_slot() {
    let cover = |d: &mut SimDriver, site: &SiteMap, _: &Order| {
        d.faults
            .covered_markers
            .push((site.trolley.marker_id, 0.0, f64::INFINITY))
    };
    let mut f = fixture(cover);
    let (mut m, line, size, g) = localize_line_one(&mut f);
    m.pick(&g).unwrap();
    m.place(line.slot, size).unwrap();
    assert!(m.trolley_by_depth);
    drop(m);
    let w = &f.driver.world;
    let c = w.container_by_label(&line.container).unwrap();
    assert_eq!(w.containers[c].state, ContainerState::Released);
    // As near its slot's centre as from the marker (the place test's bound).
    let off = off_slot(w, &line.container, line.slot);
    eprintln!(
        "placed from depth {:.1} mm off its slot's centre",
        off * 1e3
    );
    assert!(off < 0.03, "{off}");
    // Without a trolley size in the site there is nothing to look for.
    let mut f = fixture(cover);
    f.site.trolley.size = None;
    let (mut m, line, size, g) = localize_line_one(&mut f);
    m.pick(&g).unwrap();
    let e = failure(m.place(line.slot, size));
    assert_eq!(
        (e.step, e.reason),
        (Step::NavigateTrolley, Reason::MarkerNotFound)
    );
}

/// Picks line 1's container; where it was picked.
fn pick_line_one(f: &mut Fixture) -> (PickSite, [f64; 3]) {
    let line = f.order.lines[0].clone();
    let site = f.site.clone();
    let rack = site.rack(&line.rack).unwrap();
    let size = expected_size(&site, &line);
    let mut m = mission(f);
    m.carrying = Some(size);
    let rack_fix = m.reach_rack(rack).unwrap();
    let (g, _, _) = m
        .align_and_localize(rack, &rack_fix, &line, size, 0)
        .unwrap();
    let t_odom_base = m.t_odom_base();
    m.pick(&g).unwrap();
    let p = PickSite {
        rack_fix,
        t_odom_base,
        t_odom_grasp: t_odom_base * g,
        board: rack.board_heights[line.row - 1],
    };
    (p, size)
}

#[test]
fn a_container_that_cannot_go_back_goes_to_the_reject_slot_and_never_elsewhere() {
    let rack_marker = Scenario::default_scenario().racks[0].get_ref().marker_id;
    let cover_rack_marker = |f: &mut Fixture| {
        let now = f.driver.world.time;
        f.driver
            .faults
            .covered_markers
            .push((rack_marker, now, f64::INFINITY));
        f.driver.apply_faults();
    };
    // The rack marker covered from now on: the way back finds the rack from
    // its location markers, and the container goes back where it stood.
    let mut f = fixture(no_faults);
    let start = {
        let label = &f.order.lines[0].container;
        let c = f.driver.world.container_by_label(label).unwrap();
        f.driver.world.t_world_container(c)
    };
    let (p, size) = pick_line_one(&mut f);
    cover_rack_marker(&mut f);
    let site = f.site.clone();
    let mut m = mission(&mut f);
    m.carrying = Some(size);
    let r = m.put_back(&site.racks[0], Some(p), size).unwrap();
    assert_eq!(r.reason, Reason::ReturnedToShelf);
    drop(m);
    let (dxy, dz) = offset(&f.driver.world, &f.order.lines[0].container, &start);
    assert!(dxy < 0.03 && dz.abs() < 0.005, "{dxy} {dz}");

    // Without that fallback the way back to the shelf fails.
    let put_back_unaided = |f: &mut Fixture| {
        let (p, size) = pick_line_one(f);
        cover_rack_marker(f);
        let site = f.site.clone();
        let mut m = mission_with(f, markers_only());
        m.carrying = Some(size);
        m.put_back(&site.racks[0], Some(p), size).unwrap().reason
    };
    let mut f = reject_slot_fixture();
    assert_eq!(put_back_unaided(&mut f), Reason::PlacedOnRejectSlot);
    let w = &f.driver.world;
    let reject = w.trolley.t_world_reject_slot.unwrap();
    let label = &f.order.lines[0].container;
    let (dxy, _) = offset(w, label, &reject);
    assert!(dxy < 0.03, "{dxy} m from the reject slot");
    assert!(!f.driver.robot.grip().holding);

    // Without a reject slot the container stays in the gripper.
    let mut f = fixture(no_faults);
    assert_eq!(put_back_unaided(&mut f), Reason::ReturnFailed);
    assert!(f.driver.robot.grip().holding, "never opened elsewhere");
}

/// The default warehouse (seed 1) of the hard tier with only its arm collisions on.
fn arm_collision_fixture() -> Fixture {
    let mut scenario = Scenario::default_scenario();
    scenario.randomize.tier = kitpick_sim::Tier::Hard;
    scenario.randomize.hard = kitpick_sim::HardWorld {
        arm_collisions: true,
        self_occlusion: false,
        ..Default::default()
    };
    let world = World::new(&scenario, 1);
    let site = site_from_world(&world);
    let order = Order::default_for(&site, "T-1");
    Fixture {
        driver: SimDriver::new(world, 1),
        site,
        order,
    }
}

#[test]
fn with_arm_collisions_on_the_default_pick_and_place_still_work() {
    let mut f = arm_collision_fixture();
    let (mut m, line, size, g) = localize_line_one(&mut f);
    m.pick(&g).unwrap();
    m.place(line.slot, size).unwrap();
    assert_eq!(m.robot.state().fault, None);
}

#[test]
fn a_place_in_the_front_row_carries_the_container_over_its_placed_neighbours() {
    let mut f = arm_collision_fixture();
    let (mut m, line, size, g) = localize_line_one(&mut f);
    m.pick(&g).unwrap();
    drop(m);
    // The front row's first two slots taken: on its way to the third, the
    // container, held by its near lip, reaches over them.
    for (l, column) in f.order.lines[1..3].iter().zip([1, 2]) {
        f.driver.restore_placed(&l.container, 1, column);
    }
    // Where the base stops for the place, the held container stays clear of
    // them (the base's drive itself is not collision-checked).
    let mut m = mission(&mut f);
    m.carrying = Some(size);
    m.approach_trolley().unwrap();
    drop(m);
    let touching = f.driver.robot.arm_contacts(&f.driver.world);
    assert!(touching.is_empty(), "{touching:?}");
    let mut m = mission(&mut f);
    m.carrying = Some(size);
    m.place([1, 3], size).unwrap();
    assert_eq!(m.robot.state().fault, None);
    drop(m);
    let slot = f
        .driver
        .world
        .trolley
        .slots
        .iter()
        .find(|s| s.row == 1 && s.column == 3);
    let (dxy, _) = offset(
        &f.driver.world,
        &line.container,
        &slot.unwrap().t_world_slot,
    );
    assert!(dxy < 0.01, "{dxy} m from its slot");
}

#[test]
fn a_place_in_front_of_a_placed_container_keeps_clear_of_it() {
    let mut f = arm_collision_fixture();
    let (mut m, _, size, g) = localize_line_one(&mut f);
    m.pick(&g).unwrap();
    drop(m);
    // Behind the front row's first slot a container as deep as the slots
    // are long, placed 1 cm off towards the front.
    let behind = f.order.lines[1].clone();
    f.driver.restore_placed(&behind.container, 2, 1);
    let w = &mut f.driver.world;
    let c = w.container_by_label(&behind.container).unwrap();
    let t_world_trolley = w.trolley.t_world_trolley;
    let pose = w.t_world_container(c);
    let toward_front = t_world_trolley.rotation * Vec3::new(0.0, -0.01, 0.0);
    w.set_container_pose(
        c,
        Pose::from_parts(
            (pose.translation.vector + toward_front).into(),
            pose.rotation,
        ),
    );
    let behind_size = expected_size(&f.site, &behind);
    let mut m = mission(&mut f);
    m.carrying = Some(size);
    m.placed = vec![([2, 1], behind_size)];
    let shift = m.slot_shift([1, 1], size);
    let expected = 0.30 - (size[1] + behind_size[1]) / 2.0 - 0.015;
    assert!(
        (shift - expected.min(0.0)).abs() < 1e-9,
        "{shift} {expected}"
    );
    m.place([1, 1], size).unwrap();
    assert_eq!(m.robot.state().fault, None);
    // With nothing placed, a slot's centre.
    m.placed.clear();
    assert_eq!(m.slot_shift([1, 1], size), 0.0);
}

#[test]
fn an_arm_collision_fails_the_pick_backs_out_and_clears_for_the_retry() {
    let mut f = arm_collision_fixture();
    let (m, line, size, g) = localize_line_one(&mut f);
    drop(m);
    // A bar left across the approach, 7 cm in front of the lip (after the
    // localization saw the shelf without it).
    let w = &mut f.driver.world;
    let c = w.container_by_label(&line.container).unwrap();
    let mut bar = kitpick_sim::Object::cuboid(
        Vec3::zeros(),
        0.0,
        Vec3::new(0.10, 0.04, 0.02),
        kitpick_sim::ObjectKind::Structure,
    );
    bar.t_world_object = w.t_world_grasp(c) * Pose::translation(0.0, 0.0, -0.07);
    let bar = w.scene.add_dynamic(bar);
    let mut m = mission(&mut f);
    m.carrying = Some(size);
    let e = failure(m.pick(&g));
    assert_eq!(
        (e.step, e.reason, e.detail.as_str()),
        (
            Step::Pick,
            Reason::Collision,
            "gripper hit the rack structure"
        )
    );
    // Backed out to the pregrasp, the fault cleared by that motion.
    assert_eq!(m.robot.state().fault, None);
    assert!(!m.robot.gripper().holding);
    let pregrasp = hand_at_grasp(&g) * Pose::translation(-0.12, 0.0, 0.0);
    assert!(translation_error(&m.robot.hand_pose(), &pregrasp) < 1e-3);
    drop(m);
    // The bar gone, the pick from the same localization goes through.
    f.driver
        .world
        .scene
        .set_pose(bar, Pose::translation(-100.0, -100.0, -100.0));
    let mut m = mission(&mut f);
    m.carrying = Some(size);
    m.pick(&g).unwrap();
    drop(m);
    assert_eq!(f.driver.world.containers[c].state, ContainerState::Held);
}

#[test]
fn an_arm_collision_in_the_place_fails_it_and_keeps_the_container_carried_over_the_trolley() {
    let mut f = arm_collision_fixture();
    let line = f.order.lines[0].clone();
    let size = expected_size(&f.site, &line);
    pick_line_one(&mut f);
    // A box left standing on the slot: the held container comes down onto it.
    let w = &mut f.driver.world;
    let slot = w
        .trolley
        .slots
        .iter()
        .find(|s| s.row == line.slot[0] && s.column == line.slot[1])
        .unwrap()
        .t_world_slot;
    let mut b = kitpick_sim::Object::cuboid(
        Vec3::zeros(),
        0.0,
        Vec3::new(0.2, 0.2, 0.25),
        kitpick_sim::ObjectKind::Obstacle,
    );
    b.t_world_object = slot * Pose::translation(0.0, 0.0, 0.125);
    w.scene.add_dynamic(b);
    let mut m = mission(&mut f);
    m.carrying = Some(size);
    let e = failure(m.place(line.slot, size));
    assert_eq!(
        (e.step, e.reason, e.detail.as_str()),
        (
            Step::Place,
            Reason::Collision,
            "held container C-1001 hit an obstacle"
        )
    );
    assert_eq!(m.robot.state().fault, None);
    assert!(m.robot.gripper().holding, "never opened off the slot");
    let carried = m.over_trolley_pose(m.trolley_clearance(size));
    assert!(translation_error(&m.robot.hand_pose(), &carried) < 1e-3);
}

/// The trolley's frame at the reach, where the place is planned from: its
/// direction from its front in depth is within 0.1° of the truth (its
/// marker's normal alone was 0.5–1.2° off in these worlds); its place is
/// the marker's across the front, and along the normal within 3 mm, also
/// where the marker was read only from afar (hard kit 7007: 61 mm off from
/// the far marker's range, its containers put 2.5–7 cm short of their slots).
#[test]
fn at_the_reach_the_trolley_is_placed_and_turned_by_its_front_in_depth() {
    let mut found = 0;
    for seed in (1003..1009).chain([7007]) {
        let mut sc = Scenario::default_scenario();
        sc.randomize.tier = kitpick_sim::Tier::Hard;
        let world = World::new(&sc, seed);
        let site = site_from_world(&world);
        let order = Order::default_for(&site, "T-1");
        let mut f = Fixture {
            driver: SimDriver::new(world, seed),
            site,
            order,
        };
        let t_world_trolley = f.driver.world.trolley.t_world_trolley;
        let mut m = mission(&mut f);
        let fix = m.approach_trolley().unwrap();
        let front = m.trolley_front;
        drop(m);
        let r = &f.driver.robot;
        let t_odom_world = r.t_odom_base * r.t_world_base.inverse();
        let t_odom_trolley = t_odom_world * t_world_trolley;
        let normal = t_odom_trolley.rotation * -Vec3::y();
        let off = fix.normal.xy().angle(&normal.xy()).to_degrees();
        let rel = fix.pos - t_odom_trolley.translation.vector;
        let (lateral, along) = (rel.dot(&fix.right()), rel.dot(&normal));
        // The marker read from afar only (7007) is a centimetre off to the side.
        let side = if seed == 7007 { 0.015 } else { 0.002 };
        assert!(lateral.abs() < side, "seed {seed}: {lateral} m");
        eprintln!(
            "seed {seed}: trolley direction {off:.3}° off ({}), place {:.1} mm across, {:.1} mm along",
            if front.is_some() {
                "its front in depth"
            } else {
                "its marker"
            },
            lateral * 1e3,
            along * 1e3
        );
        if let Some(d) = front {
            found += 1;
            assert!((d.width_m - 0.9).abs() < 0.04, "seed {seed}: {d:?}");
            assert!(off < 0.1, "seed {seed}: {off}°");
            assert!(
                along.abs() < 0.003,
                "seed {seed}: {along} m along the normal"
            );
        }
    }
    assert!(found >= 6, "the front found at {found} of 7 reaches");
}
