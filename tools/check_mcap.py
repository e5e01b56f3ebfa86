#!/usr/bin/env python3
"""Checks a kitpick recording (MCAP) with an independent reader.

    check_mcap.py RUN.mcap --journal JOURNAL.jsonl [--cameras CAMERAS.json] [--expect-person]
    check_mcap.py VIEWS.mcap --render [--cameras CAMERAS.json]      (kitpick sim render --record)

JOURNAL.jsonl is `kitpick journal show --json` of the run; CAMERAS.json maps
camera frame ids to the expected intrinsics ({"hand_camera": {"width": ..,
"height": .., "fx": .., "fy": .., "cx": .., "cy": ..}, ...}).

Checks: every documented topic is present with its schema; every message
decodes (protobuf with mcap-protobuf-support, JSON with json); the frame tree
is one tree rooted at `odom` (each frame has one parent, every frame a
message names is in it); every accepted grasp pose in the journal equals the
one published on /localization/grasp at its time within 1 µm (position) and
1e-6 (quaternion); image sizes and intrinsics match the cameras and the
calibrations; log times and message timestamps never run backwards per
topic (per transform for /tf). Prints one line per check; exits 1 on the
first failure.
"""

import argparse
import json
import math
import sys
from collections import defaultdict

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

REQUIRED = {
    "/tf": "foxglove.FrameTransforms",
    "/camera/hand/image": "foxglove.RawImage",
    "/camera/hand/calibration": "foxglove.CameraCalibration",
    "/camera/hand/depth": "foxglove.PointCloud",
    "/localization/planes": "foxglove.PointCloud",
    "/localization/scene": "foxglove.SceneUpdate",
    "/localization/grasp": "foxglove.PoseInFrame",
    "/localization/error": "kitpick.LocalizationError",
    "/truth/grasp": "foxglove.PoseInFrame",
    "/base/path": "foxglove.PosesInFrame",
    "/base/plan": "foxglove.PosesInFrame",
    "/site": "foxglove.SceneUpdate",
    "/safety/distance": "kitpick.SafetyCheck",
    "/journal": "foxglove.Log",
}
# Topics by pattern: (prefix, suffix) -> schema.
PATTERNS = {
    ("/camera/", "/image"): "foxglove.RawImage",
    ("/camera/", "/calibration"): "foxglove.CameraCalibration",
    ("/safety/", "/depth"): "foxglove.RawImage",
    ("/safety/", "/calibration"): "foxglove.CameraCalibration",
    ("/safety/", "/person"): "foxglove.ImageAnnotations",
}
# `kitpick sim render --record`: the views with their ground truth, rooted at `world`.
REQUIRED_RENDER = {
    "/tf": "foxglove.FrameTransforms",
    "/render/hand_grey/image": "foxglove.RawImage",
    "/render/hand_grey/calibration": "foxglove.CameraCalibration",
    "/render/hand_depth/depth": "foxglove.PointCloud",
    "/truth/grasp": "foxglove.PoseInFrame",
    "/truth/scene": "foxglove.SceneUpdate",
}
BYTES_PER_PIXEL = {"mono8": 1, "16UC1": 2}


def fail(msg):
    print(f"FAIL: {msg}")
    sys.exit(1)


def ok(msg):
    print(f"ok: {msg}")


def ts_ns(t):
    return t.seconds * 1_000_000_000 + t.nanos


def find_key(v, key):
    """Yields every value under `key` anywhere in a JSON value."""
    if isinstance(v, dict):
        for k, x in v.items():
            if k == key:
                yield x
            else:
                yield from find_key(x, key)
    elif isinstance(v, list):
        for x in v:
            yield from find_key(x, key)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mcap")
    ap.add_argument("--journal")
    ap.add_argument("--render", action="store_true")
    ap.add_argument("--cameras")
    ap.add_argument("--expect-person", action="store_true")
    a = ap.parse_args()
    if not a.render and not a.journal:
        ap.error("--journal is needed for a run's recording")
    required = REQUIRED_RENDER if a.render else REQUIRED
    root_frame = "world" if a.render else "odom"

    decoders = DecoderFactory()
    with open(a.mcap, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            fail("no summary section (the file was not finished)")
        chunks = list(summary.chunk_indexes)
        compressions = {c.compression for c in chunks}
        if not chunks or not compressions <= {"zstd", "lz4"}:
            fail(f"chunks compressed with {compressions or 'nothing'}; zstd or lz4 expected")
        ok(f"{len(chunks)} chunks, compression {sorted(compressions)}")
        topics = {}
        for ch in summary.channels.values():
            sch = summary.schemas.get(ch.schema_id)
            topics[ch.topic] = (sch.name if sch else "", ch.message_encoding)
        for t, s in required.items():
            if t not in topics:
                fail(f"topic {t} missing (have {sorted(topics)})")
            if topics[t][0] != s:
                fail(f"topic {t} has schema {topics[t][0]}, not {s}")
        for t, (s, _) in topics.items():
            for (pre, suf), want in PATTERNS.items():
                if t.startswith(pre) and t.endswith(suf) and s != want:
                    fail(f"topic {t} has schema {s}, not {want}")
        if a.expect_person and not any(t.startswith("/safety/") and t.endswith("/person") for t in topics):
            fail("no /safety/<camera>/person topic although a person was in view")
        ok(f"{len(topics)} topics with their schemas: {', '.join(sorted(topics))}")

        f.seek(0)
        reader = make_reader(f, decoder_factories=[decoders])
        counts = defaultdict(int)
        last_log = {}
        last_stamp = {}
        parents = {}
        used_frames = set()
        images = []  # (topic, frame_id, stamp, width, height, encoding, step, len)
        calibrations = {}  # (frame_id, stamp) -> calibration
        grasps = []  # (log_time, pose)
        logs = []
        for schema, channel, message in reader.iter_messages():
            t = channel.topic
            counts[t] += 1
            if message.log_time < last_log.get(t, 0):
                fail(f"{t}: log time runs backwards at {message.log_time}")
            last_log[t] = message.log_time
            if channel.message_encoding == "json":
                try:
                    msg = json.loads(message.data)
                except ValueError as e:
                    fail(f"{t}: a message does not decode as JSON: {e}")
                continue
            try:
                msg = decoders.decoder_for(channel.message_encoding, schema)(message.data)
            except Exception as e:  # any decoding error is a failure
                fail(f"{t}: a message does not decode: {e}")

            def stamp_check(key, ts):
                n = ts_ns(ts)
                if n < last_stamp.get(key, 0):
                    fail(f"{key}: message timestamps run backwards ({n} after {last_stamp[key]})")
                last_stamp[key] = n

            name = schema.name
            if name == "foxglove.FrameTransforms":
                for tr in msg.transforms:
                    p = parents.get(tr.child_frame_id)
                    if p is not None and p != tr.parent_frame_id:
                        fail(f"frame {tr.child_frame_id} has two parents: {p} and {tr.parent_frame_id}")
                    parents[tr.child_frame_id] = tr.parent_frame_id
                    q = tr.rotation
                    if abs(math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2) - 1.0) > 1e-6:
                        fail(f"transform {tr.parent_frame_id}->{tr.child_frame_id}: rotation not a unit quaternion")
                    stamp_check(f"/tf {tr.parent_frame_id}->{tr.child_frame_id}", tr.timestamp)
                continue
            if hasattr(msg, "timestamp") and msg.HasField("timestamp"):
                stamp_check(t, msg.timestamp)
            if name == "foxglove.SceneUpdate":
                for e in msg.entities:
                    used_frames.add(e.frame_id)
            elif hasattr(msg, "frame_id"):
                used_frames.add(msg.frame_id)
            if name == "foxglove.RawImage":
                images.append((t, msg.frame_id, ts_ns(msg.timestamp), msg.width, msg.height, msg.encoding, msg.step, len(msg.data)))
            elif name == "foxglove.CameraCalibration":
                calibrations[(msg.frame_id, ts_ns(msg.timestamp))] = msg
            elif name == "foxglove.PointCloud":
                if msg.point_stride == 0 or len(msg.data) % msg.point_stride:
                    fail(f"{t}: cloud data is not a whole number of points")
            elif t == "/localization/grasp":
                grasps.append((message.log_time, msg.pose))
            elif t == "/journal":
                logs.append(msg)
        for t in topics:
            if counts[t] == 0:
                fail(f"topic {t} has no messages")
        ok(f"{sum(counts.values())} messages decode; log times and timestamps never run backwards")

    # The frame tree: one root, odom; every frame used is in it.
    def root(fr):
        seen = set()
        while fr in parents:
            if fr in seen:
                fail(f"frame tree has a cycle through {fr}")
            seen.add(fr)
            fr = parents[fr]
        return fr
    frames = set(parents) | set(parents.values())
    roots = {root(fr) for fr in frames}
    if roots != {root_frame}:
        fail(f"frame tree has roots {roots}, not just {root_frame}")
    needed = ["base", "hand", "hand_grey", "hand_depth"] if a.render else ["base", "hand", "hand_camera", "hand_depth"]
    for need in needed:
        if need not in frames:
            fail(f"frame {need} not in the tree")
    missing = used_frames - frames
    if missing:
        fail(f"messages name frames not in the tree: {sorted(missing)}")
    racks = sorted(fr for fr in frames if fr.startswith("rack_"))
    markers = sorted(fr for fr in frames if fr.startswith("marker_"))
    if not racks or not markers or not any(fr.startswith("trolley_") for fr in frames):
        fail(f"racks {racks}, markers {markers} or the trolley missing from the tree")
    ok(f"frame tree of {len(frames)} frames rooted at {root_frame} ({len(racks)} racks, {len(markers)} markers); every frame used is in it")

    # Images: sizes against their calibration and the cameras.
    cams = json.load(open(a.cameras)) if a.cameras else {}
    for (t, fid, st, w, h, enc, step, n) in images:
        bpp = BYTES_PER_PIXEL.get(enc)
        if bpp is None:
            fail(f"{t}: unexpected encoding {enc}")
        if step < w * bpp or n != step * h:
            fail(f"{t}: {w}x{h} {enc} with step {step} and {n} bytes")
        cal = calibrations.get((fid, st))
        if cal is None:
            fail(f"{t}: no calibration for {fid} at {st}")
        if (cal.width, cal.height) != (w, h):
            fail(f"{t}: image {w}x{h}, calibration {cal.width}x{cal.height}")
        want = cams.get(fid)
        if want:
            k = list(cal.K if hasattr(cal, "K") else cal.k)
            got = {"width": w, "height": h, "fx": k[0], "fy": k[4], "cx": k[2], "cy": k[5]}
            for key, v in want.items():
                if abs(got[key] - v) > 1e-9:
                    fail(f"{t}: {key} {got[key]} but the camera has {v}")
    checked = sorted({fid for (_, fid, *_rest) in images if fid in cams})
    hand = "hand_grey" if a.render else "hand_camera"
    if cams and hand not in checked:
        fail("no hand camera image checked against the camera")
    ok(f"{len(images)} images match their calibrations; intrinsics of {checked} match the cameras")
    if a.render:
        print("all checks passed")
        return

    # Journal: every grasp pose equals the published one at its time.
    records = [json.loads(line) for line in open(a.journal) if line.strip()]
    seqs = {r["seq"]: r["hash"] for r in records}
    logged = {}
    for m in logs:
        logged[m.line] = m.message
    for seq, h in seqs.items():
        if seq not in logged or h not in logged[seq] or not logged[seq].startswith(f"#{seq} "):
            fail(f"journal record {seq} (hash {h[:12]}…) not on /journal")
    ok(f"{len(seqs)} journal records on /journal with their sequence numbers and hashes")
    n = 0
    for r in records:
        for g in find_key(r["payload"], "grasp_base"):
            if not g:
                continue
            t = round(r["payload"]["robot_time_s"] * 1e9)
            cands = [(abs(lt - t), p) for (lt, p) in grasps if abs(lt - t) < 1_000_000_000]
            if not cands:
                fail(f"record {r['seq']}: no grasp pose published near {t} ns")
            # The nearest in time, and of those the closest (a retry may publish two in one instant).
            best = min(cands, key=lambda c: (c[0], 0))[0]
            poses = [p for (d, p) in cands if d == best]
            def dist(p):
                pos, q = p.position, p.orientation
                dp = math.dist([pos.x, pos.y, pos.z], g["position"])
                qq = g["orientation_xyzw"]
                dq = min(math.dist([q.x, q.y, q.z, q.w], qq), math.dist([-q.x, -q.y, -q.z, -q.w], qq))
                return dp, dq
            dp, dq = min((dist(p) for p in poses), key=lambda d: d[0])
            if dp > 1e-6 or dq > 1e-6:
                fail(f"record {r['seq']}: published grasp differs by {dp*1e6:.3f} µm, quaternion {dq:.2e}")
            n += 1
    if n == 0:
        fail("no grasp pose in the journal")
    ok(f"{n} grasp poses equal the journal's within 1 µm")
    print("all checks passed")


if __name__ == "__main__":
    main()
