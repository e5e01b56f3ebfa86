#!/usr/bin/env python3
"""Drives a Spot (the real one, or `kitpick sim serve --spot`) through the
official Spot SDK (bosdyn-client) exactly as a Spot user would, and checks
the figures, not only that the calls returned.

    KITPICK_SPOT_PASSWORD=kitpick python3 tools/spot_sdk_check.py \
        --host 127.0.0.1 --port 50051 --ca /tmp/spot/ca.pem [--expect-skew 3.7] [--report out.json]

Exit code 0 when every check passed, 1 when one failed (each printed as
`ok …` or `FAIL …`), 2 for bad arguments. Needs bosdyn-client 5.2.0.

On a real robot this moves it: run it only with room around the robot and
the E-Stop at hand.
"""
import argparse
import json
import math
import os
import sys
import time

import numpy as np

import bosdyn.client
from bosdyn.api import estop_pb2, image_pb2, robot_command_pb2
from bosdyn.api import arm_command_pb2, gripper_command_pb2, synchronized_command_pb2
from bosdyn.client import frame_helpers
from bosdyn.client.auth import InvalidLoginError
from bosdyn.client.directory import DirectoryClient
from bosdyn.client.power import EstoppedError
from bosdyn.client.estop import EstopClient, EstopEndpoint, EstopKeepAlive
from bosdyn.client.image import ImageClient, UnknownImageSourceError, build_image_request
from bosdyn.client.lease import LeaseClient, LeaseKeepAlive
from bosdyn.client.robot_command import (
    RobotCommandBuilder,
    RobotCommandClient,
    block_until_arm_arrives,
    blocking_stand,
)
from bosdyn.client.robot_state import RobotStateClient

SERVICES = ["auth", "directory", "robot-id", "time-sync", "estop", "lease", "power",
            "robot-state", "robot-command", "image"]

results = []


def check(name, ok, figure=""):
    results.append({"check": name, "ok": bool(ok), "figure": str(figure)})
    print(("ok   " if ok else "FAIL ") + name + (": " + str(figure) if figure != "" else ""), flush=True)
    return ok


def expect_error(name, fn, error_types):
    try:
        fn()
    except error_types as e:
        return check(name, True, type(e).__name__)
    except Exception as e:  # noqa: BLE001 - report what came instead
        return check(name, False, "raised %s: %s" % (type(e).__name__, e))
    return check(name, False, "no error")


def t_a_b(state, a, b):
    return frame_helpers.get_a_tform_b(state.kinematic_state.transforms_snapshot, a, b)


def wait_gripper(command_client, cmd_id, timeout=5.0):
    deadline = time.time() + timeout
    status = None
    while time.time() < deadline:
        fb = command_client.robot_command_feedback(cmd_id)
        g = fb.feedback.synchronized_feedback.gripper_command_feedback.claw_gripper_feedback
        status = g.status
        if status in (gripper_command_pb2.ClawGripperCommand.Feedback.STATUS_AT_GOAL,
                      gripper_command_pb2.ClawGripperCommand.Feedback.STATUS_APPLYING_FORCE):
            return status
        time.sleep(0.05)
    return status


def floor_check(shot, source, state_before):
    """Decodes a body depth image and compares it with the floor plane seen
    through the image's own camera pose: the depth is right when most pixels
    that look at the floor measure the floor's distance."""
    img = shot.shot.image
    depth = np.frombuffer(img.data, dtype=np.uint16).reshape(img.rows, img.cols)
    z = depth.astype(np.float64) / source.depth_scale
    k = source.pinhole.intrinsics
    t_odom_cam = frame_helpers.get_a_tform_b(
        shot.shot.transforms_snapshot, "odom", shot.shot.frame_name_image_sensor)
    t_odom_body = frame_helpers.get_a_tform_b(shot.shot.transforms_snapshot, "odom", "body")
    # The floor is the plane through the robot's feet: `body` stands 0.5 m
    # above it in the simulator; on a real robot read it from the foot frames.
    floor_z = t_odom_body.z - 0.5
    rot = t_odom_cam.rot.to_matrix()
    origin = np.array([t_odom_cam.x, t_odom_cam.y, t_odom_cam.z])
    vs, us = np.mgrid[0:img.rows:4, 0:img.cols:4]
    rays = np.stack([(us - k.principal_point.x) / k.focal_length.x,
                     (vs - k.principal_point.y) / k.focal_length.y,
                     np.ones_like(us, dtype=np.float64)], axis=-1)
    dirs = rays @ rot.T
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (floor_z - origin[2]) / dirs[..., 2]
    expected = np.where((s > 0) & (s < 8.0), s, np.nan)  # depth along the optical axis = s
    measured = z[::4, ::4]
    valid = np.isfinite(expected) & (measured > 0)
    rel = np.abs(measured[valid] - expected[valid]) / expected[valid]
    floor = rel < 0.05
    frac = float(floor.mean()) if rel.size else 0.0
    med = float(np.median(rel[floor])) if floor.any() else float("nan")
    return frac, med, int(valid.sum())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--ca", required=True, help="the robot's CA certificate (PEM)")
    ap.add_argument("--user", default="user")
    ap.add_argument("--expect-skew", type=float, default=None,
                    help="the robot clock's known offset, seconds (the served simulator's --clock-skew)")
    ap.add_argument("--estop-timeout", type=float, default=3.0)
    ap.add_argument("--report", default=None, help="write the checks as JSON")
    a = ap.parse_args()
    password = os.environ.get("KITPICK_SPOT_PASSWORD", "kitpick")
    if not os.path.exists(a.ca):
        print("no CA certificate at %s" % a.ca, file=sys.stderr)
        return 2

    sdk = bosdyn.client.create_standard_sdk("kitpick-sdk-check")
    sdk.load_robot_cert(a.ca)  # before create_robot: the robot copies the SDK's certificate
    robot = sdk.create_robot(a.host)
    robot.update_secure_channel_port(a.port)

    # --- authentication, directory, identity, time ---------------------------
    expect_error("wrong password is refused", lambda: robot.authenticate(a.user, password + "x"),
                 InvalidLoginError)
    robot.authenticate(a.user, password)
    check("authenticated", robot.user_token is not None and len(robot.user_token) > 8)
    robot.sync_with_directory()
    entries = robot.ensure_client(DirectoryClient.default_service_name).list()
    listed = {e.name: (e.type, e.authority) for e in entries}
    check("directory lists the kitting services with types and authorities",
          all(s in listed and listed[s][1] and listed[s][0] == robot.service_type_by_name[s]
              for s in SERVICES),
          " ".join("%s@%s" % (n, listed[n][1]) for n in sorted(listed)))
    robot_id = robot.get_id()
    check("robot id", robot_id.species == "spot" and robot_id.nickname != "",
          "%s %s %s" % (robot_id.species, robot_id.nickname, robot_id.serial_number))
    robot.time_sync.wait_for_sync(timeout_sec=5.0)
    skew = robot.time_sync.endpoint.clock_skew.ToNanoseconds() * 1e-9
    if a.expect_skew is not None:
        check("time sync finds the robot clock's skew", abs(skew - a.expect_skew) < 0.05,
              "%.4f s (expected %.4f s)" % (skew, a.expect_skew))
    else:
        check("time sync established", robot.time_sync.has_established_time_sync, "%.4f s" % skew)

    state_client = robot.ensure_client(RobotStateClient.default_service_name)
    command_client = robot.ensure_client(RobotCommandClient.default_service_name)
    image_client = robot.ensure_client(ImageClient.default_service_name)
    estop_client = robot.ensure_client(EstopClient.default_service_name)
    lease_client = robot.ensure_client(LeaseClient.default_service_name)

    state = state_client.get_robot_state()
    check("robot state: motors off at start", not robot.is_powered_on(),
          state.power_state.motor_power_state)
    check("robot state: has an arm", robot.has_arm())
    t_odom_body = t_a_b(state, "odom", "body")
    check("frame tree: odom -> body", t_odom_body is not None,
          "body %.3f m above odom" % (t_odom_body.z if t_odom_body else float("nan")))
    snapshot_frames = set(state.kinematic_state.transforms_snapshot.child_to_parent_edge_map)
    need = {"body", "flat_body", "odom", "vision", "hand", "hand_depth_sensor", "frontleft_fisheye"}
    check("frame tree: Spot's frames present", need <= snapshot_frames, sorted(need - snapshot_frames))

    # --- E-Stop and lease -------------------------------------------------------
    lease_keepalive = LeaseKeepAlive(lease_client, must_acquire=True, return_at_exit=True)
    leases = lease_client.list_leases()
    owner = [r.lease_owner.client_name for r in leases if r.resource == "body"]
    check("lease acquired", owner and owner[0] != "", owner)
    expect_error("power on without an E-Stop endpoint is refused", lambda: robot.power_on(timeout_sec=5),
                 EstoppedError)
    endpoint = EstopEndpoint(estop_client, "kitpick-sdk-check", a.estop_timeout)
    endpoint.force_simple_setup()
    estop_keepalive = EstopKeepAlive(endpoint)
    status = estop_client.get_status()
    check("E-Stop released after check-in", status.stop_level == estop_pb2.ESTOP_LEVEL_NONE,
          estop_pb2.EstopStopLevel.Name(status.stop_level))

    # --- power and stand --------------------------------------------------------
    robot.power_on(timeout_sec=20)
    check("powered on", robot.is_powered_on())
    blocking_stand(command_client, timeout_sec=10)
    fb = command_client.robot_command_feedback(
        command_client.robot_command(RobotCommandBuilder.synchro_stand_command()))
    check("standing", fb.feedback.synchronized_feedback.mobility_command_feedback.stand_feedback.status
          in (1, 2))

    # --- images (before the base moves: odom still coincides with the floor) ----
    sources = {s.name: s for s in image_client.list_image_sources()}
    wanted = ["hand_depth", "hand_image", "frontleft_fisheye_image", "frontleft_depth"]
    check("image sources listed", all(w in sources for w in wanted), sorted(sources))
    check("image sources have pinhole intrinsics",
          all(s.HasField("pinhole") and s.pinhole.intrinsics.focal_length.x > 0 for s in sources.values()))
    hd = sources.get("hand_depth")
    check("hand_depth: 224x171, depth scale 1000",
          hd is not None and (hd.cols, hd.rows, hd.depth_scale) == (224, 171, 1000.0),
          hd and (hd.cols, hd.rows, hd.depth_scale))
    shots = image_client.get_image_from_sources(wanted)
    by_name = {s.source.name: s for s in shots}
    check("get_image_from_sources answers in order", [s.source.name for s in shots] == wanted)
    for name in wanted:
        s = by_name[name]
        img = s.shot.image
        src = sources[name]
        if src.image_type == image_pb2.ImageSource.IMAGE_TYPE_DEPTH:
            ok = (img.format == image_pb2.Image.FORMAT_RAW
                  and img.pixel_format == image_pb2.Image.PIXEL_FORMAT_DEPTH_U16
                  and len(img.data) == 2 * img.rows * img.cols)
        else:
            ok = (img.format == image_pb2.Image.FORMAT_JPEG and img.data[:2] == b"\xff\xd8"
                  and img.data[-2:] == b"\xff\xd9")
        t_body_sensor = frame_helpers.get_a_tform_b(s.shot.transforms_snapshot, "body",
                                                   s.shot.frame_name_image_sensor)
        acq = s.shot.acquisition_time.seconds + s.shot.acquisition_time.nanos * 1e-9
        robot_now = time.time() + skew
        check("%s: %dx%d %s, sensor frame %s, acquired %.2f s ago (robot clock)" % (
            name, img.cols, img.rows, image_pb2.Image.Format.Name(img.format),
            s.shot.frame_name_image_sensor, robot_now - acq),
            ok and t_body_sensor is not None and -0.5 < robot_now - acq < 5.0)
    raw = image_client.get_image([build_image_request("frontleft_fisheye_image",
                                                      image_format=image_pb2.Image.FORMAT_RAW)])[0]
    check("RAW greyscale on request",
          raw.shot.image.format == image_pb2.Image.FORMAT_RAW
          and len(raw.shot.image.data) == raw.shot.image.rows * raw.shot.image.cols == 640 * 480)
    frac, med, n = floor_check(by_name["frontleft_depth"], sources["frontleft_depth"], state)
    check("frontleft_depth decodes with its depth scale to the floor's distance", frac > 0.3 and med < 0.02,
          "%.0f %% of %d floor pixels within 5 %%, median error %.2f %%" % (100 * frac, n, 100 * med))
    hand = np.frombuffer(by_name["hand_depth"].shot.image.data, dtype=np.uint16)
    check("hand_depth values are millimetres", hand.max() < 20000, "max %d" % hand.max())
    expect_error("unknown image source is refused",
                 lambda: image_client.get_image_from_sources(["no_such_camera"]), UnknownImageSourceError)

    # --- base velocity with an end time on the robot clock ----------------------
    before = t_a_b(state_client.get_robot_state(), "odom", "body")
    duration, speed = 2.0, 0.3
    command_client.robot_command(RobotCommandBuilder.synchro_velocity_command(v_x=speed, v_y=0.0, v_rot=0.0),
                                 end_time_secs=time.time() + duration)
    time.sleep(duration + 1.0)
    mid = t_a_b(state_client.get_robot_state(), "odom", "body")
    time.sleep(0.5)
    after = t_a_b(state_client.get_robot_state(), "odom", "body")
    moved = math.hypot(mid.x - before.x, mid.y - before.y)
    check("velocity command moved the base %.2f m/s x %.1f s in odom" % (speed, duration),
          abs(moved - speed * duration) < 0.1, "%.3f m" % moved)
    check("base stopped by itself at end_time", math.hypot(after.x - mid.x, after.y - mid.y) < 0.005,
          "%.4f m after" % math.hypot(after.x - mid.x, after.y - mid.y))
    expect_error("a velocity command that already ended is refused",
                 lambda: command_client.robot_command(
                     RobotCommandBuilder.synchro_velocity_command(v_x=0.1, v_y=0.0, v_rot=0.0),
                     end_time_secs=time.time() - 1.0),
                 bosdyn.client.robot_command.ExpiredError)

    # --- arm ----------------------------------------------------------------------
    cmd_id = command_client.robot_command(RobotCommandBuilder.arm_ready_command())
    check("arm unstowed (ready)", block_until_arm_arrives(command_client, cmd_id, timeout_sec=10))
    target = (0.7, 0.1, 0.3)
    cmd = RobotCommandBuilder.arm_pose_command(target[0], target[1], target[2], 1, 0, 0, 0, "body", 2.0)
    cmd_id = command_client.robot_command(cmd)
    arrived = block_until_arm_arrives(command_client, cmd_id, timeout_sec=10)
    hand = t_a_b(state_client.get_robot_state(), "body", "hand")
    err = math.dist((hand.x, hand.y, hand.z), target)
    check("arm Cartesian move reaches its target in body", arrived and err < 0.002, "%.1f mm" % (err * 1e3))
    fb = command_client.robot_command_feedback(cmd_id)
    cart = fb.feedback.synchronized_feedback.arm_command_feedback.arm_cartesian_feedback
    check("arm Cartesian feedback complete",
          cart.status == arm_command_pb2.ArmCartesianCommand.Feedback.STATUS_TRAJECTORY_COMPLETE,
          "distance to goal %.4f m" % cart.measured_pos_distance_to_goal)
    cmd_id = command_client.robot_command(
        RobotCommandBuilder.arm_pose_command(3.0, 0.0, 0.3, 1, 0, 0, 0, "body", 2.0))
    check("out-of-reach arm target stalls", block_until_arm_arrives(command_client, cmd_id, timeout_sec=5) is False)

    # --- gripper --------------------------------------------------------------------
    cmd_id = command_client.robot_command(RobotCommandBuilder.claw_gripper_open_fraction_command(0.5))
    st = wait_gripper(command_client, cmd_id)
    pct = state_client.get_robot_state().manipulator_state.gripper_open_percentage
    check("gripper half open", st == gripper_command_pb2.ClawGripperCommand.Feedback.STATUS_AT_GOAL
          and abs(pct - 50.0) < 1.0, "%.1f %%" % pct)
    cmd_id = command_client.robot_command(RobotCommandBuilder.claw_gripper_close_command())
    st = wait_gripper(command_client, cmd_id)
    ms = state_client.get_robot_state().manipulator_state
    check("gripper closed on nothing", st == gripper_command_pb2.ClawGripperCommand.Feedback.STATUS_AT_GOAL
          and not ms.is_gripper_holding_item and ms.gripper_open_percentage < 5.0,
          "%.1f %% open, holding %s" % (ms.gripper_open_percentage, ms.is_gripper_holding_item))
    cmd_id = command_client.robot_command(RobotCommandBuilder.arm_stow_command())
    check("arm stowed", block_until_arm_arrives(command_client, cmd_id, timeout_sec=10))

    # --- power off, then the E-Stop's check-in timeout --------------------------
    robot.power_off(cut_immediately=False, timeout_sec=20)
    check("safe power off", not robot.is_powered_on())
    robot.power_on(timeout_sec=20)
    estop_keepalive.shutdown()  # stops checking in, sends nothing
    time.sleep(a.estop_timeout + 1.0)
    st = state_client.get_robot_state()
    check("a missed E-Stop check-in cuts motor power", not robot.is_powered_on(),
          st.power_state.motor_power_error_message)
    check("robot state shows the E-Stop", any(e.state == e.STATE_ESTOPPED for e in st.estop_states))

    # --- hand back -----------------------------------------------------------------------
    lease_keepalive.shutdown()
    leases = lease_client.list_leases()
    check("lease returned", all(not r.lease_owner.client_name for r in leases if r.resource == "body"))
    endpoint.deregister()
    check("E-Stop endpoint deregistered", True)

    failed = [r for r in results if not r["ok"]]
    print("%d passed, %d failed" % (len(results) - len(failed), len(failed)))
    if a.report:
        with open(a.report, "w") as f:
            json.dump({"checks": results}, f, indent=1)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
