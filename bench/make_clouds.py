#!/usr/bin/env python3
"""Shelf-scene point clouds of a different look from kitpick's simulator,
for benchmarks only (no code shared with crates/sim: its own ray caster,
noise and layout), so `locate` is not only measured on its own test data.

    python3 bench/make_clouds.py OUT_DIR [--count N] [--seed S]
    kitpick bench locate --source OUT_DIR/*.pcd

Per scene it writes NAME.pcd (organized, ascii, NaN = no return),
NAME_unorganized.pcd (finite points only, shuffled) and for both a
NAME[.._unorganized].truth.json sidecar with gravity up and the true grasp
pose in the camera optical frame (x right, y down, z forward), which
`kitpick bench` reads to report the error.

What differs from the simulator: other pixel grids and focal lengths
(160x120, 224x171 with another lens, 320x240, 640x480), more planes (rack
uprights, a side wall, three boards), clutter (small boxes on the boards
and on the neighbours), neighbours of other heights and depths, a 1-2 cm
gap on one side in half of the scenes, range noise growing with z², random
dropouts and flying pixels along every depth edge (mixed returns between
the near and the far surface). Pure Python (no numpy), seeded.
"""
import argparse
import json
import math
import os
import random

SENSORS = [  # width, height, horizontal field of view (degrees)
    (160, 120, 60.0),
    (224, 171, 62.0),
    (320, 240, 58.0),
    (640, 480, 60.0),
]


def box(x0, x1, y0, y1, z0, z1):
    return (min(x0, x1), max(x0, x1), min(y0, y1), max(y0, y1), min(z0, z1), max(z0, z1))


def scene(rng):
    """Boxes in a level frame (x right, y down = gravity, z away from the camera) and the grasp truth."""
    zf = rng.uniform(0.32, 0.6)  # target front depth
    yb = rng.uniform(0.06, 0.14)  # board top below the camera
    w, h = rng.uniform(0.16, 0.34), rng.uniform(0.12, 0.24)
    xo = rng.uniform(-0.025, 0.025)
    clearance = h + rng.uniform(0.05, 0.12)
    boxes = [
        box(-1.5, 1.5, yb, yb + 0.025, zf - 0.03, zf + 0.45),  # board
        box(-1.5, 1.5, yb - 0.012, yb + 0.035, zf - 0.045, zf - 0.03),  # its front strip
        box(-1.5, 1.5, yb - clearance - 0.025, yb - clearance, zf - 0.03, zf + 0.45),  # board above
        box(-1.5, 1.5, yb - clearance - 0.035, yb - clearance + 0.012, zf - 0.045, zf - 0.03),
        box(-1.5, 1.5, yb + 0.33, yb + 0.36, zf - 0.03, zf + 0.45),  # board below
        box(-1.5, 1.5, -1.5, 1.5, zf + 0.46, zf + 0.48),  # back panel
    ]
    for side in (-1, 1):  # rack uprights and a wall beyond one of them
        x = side * rng.uniform(0.5, 0.7)
        boxes.append(box(x - 0.02, x + 0.02, -1.0, 1.0, zf - 0.06, zf - 0.02))
    boxes.append(box(0.85, 0.87, -1.5, 1.5, zf - 0.5, zf + 0.5))
    target = box(xo - w / 2, xo + w / 2, yb - h, yb, zf, zf + 0.3)
    boxes.append(target)
    tight = rng.random() < 0.5
    for side in (-1, 1):
        edge = xo + side * w / 2
        for k in range(2):
            gap = rng.uniform(0.01, 0.02) if (tight and side == 1 and k == 0) else rng.uniform(0.02, 0.06)
            nw = rng.uniform(0.12, 0.32)
            nh = min(rng.uniform(0.08, 0.26), clearance - 0.02)
            dz = 0.0 if (tight and side == 1 and k == 0) else rng.uniform(-0.04, 0.05)
            x0 = edge + side * gap
            x1 = x0 + side * nw
            boxes.append(box(x0, x1, yb - nh, yb, zf + dz, zf + dz + 0.3))
            # Clutter on the neighbour's top.
            for _ in range(rng.randint(0, 2)):
                cx = rng.uniform(min(x0, x1) + 0.02, max(x0, x1) - 0.02)
                s = rng.uniform(0.02, 0.05)
                boxes.append(box(cx - s / 2, cx + s / 2, yb - nh - s, yb - nh, zf + dz + 0.02, zf + dz + 0.02 + s))
            edge = x1
    # Clutter on the board in front of the neighbours (not in front of the target).
    for _ in range(rng.randint(2, 6)):
        s = rng.uniform(0.01, 0.04)
        cx = rng.choice((-1, 1)) * rng.uniform(w / 2 + 0.05, 0.45) + xo
        boxes.append(box(cx - s / 2, cx + s / 2, yb - s, yb, zf - 0.025, zf - 0.025 + s))
    grasp = (xo, yb - h, zf)
    return boxes, grasp


def rot(yaw, pitch):
    """Rotation (level frame -> camera frame): yaw about the vertical axis, then pitch about x."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    ry = [[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]
    rx = [[1, 0, 0], [0, cp, -sp], [0, sp, cp]]
    return [[sum(rx[i][k] * ry[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def mul(r, v):
    return [sum(r[i][k] * v[k] for k in range(3)) for i in range(3)]


def cast(boxes, d):
    """Nearest hit distance along the ray t·d (level frame), or None."""
    best = None
    for (x0, x1, y0, y1, z0, z1) in boxes:
        tmin, tmax = 0.05, 10.0
        ok = True
        for o0, o1, dv in ((x0, x1, d[0]), (y0, y1, d[1]), (z0, z1, d[2])):
            if abs(dv) < 1e-12:
                if not (o0 <= 0.0 <= o1):
                    ok = False
                    break
                continue
            a, b = o0 / dv, o1 / dv
            if a > b:
                a, b = b, a
            tmin, tmax = max(tmin, a), min(tmax, b)
            if tmin > tmax:
                ok = False
                break
        if ok and (best is None or tmin < best):
            best = tmin
    return best


def render(rng, boxes, width, height, hfov, r):
    fx = (width / 2) / math.tan(math.radians(hfov) / 2)
    fy = fx * rng.uniform(0.98, 1.02)
    cx, cy = width / 2 - 0.5 + rng.uniform(-2, 2), height / 2 - 0.5 + rng.uniform(-2, 2)
    rt = [[r[j][i] for j in range(3)] for i in range(3)]  # camera -> level
    z = [[None] * width for _ in range(height)]
    for v in range(height):
        for u in range(width):
            dc = [(u - cx) / fx, (v - cy) / fy, 1.0]
            t = cast(boxes, mul(rt, dc))
            if t is not None:
                z[v][u] = t  # the camera-frame z of the hit (dc has z = 1, rotation keeps t)
    # Flying pixels along every depth edge: a mixed return between the two surfaces.
    out = [row[:] for row in z]
    for v in range(height):
        for u in range(width):
            a = z[v][u]
            if a is None:
                continue
            for du, dv in ((1, 0), (0, 1), (-1, 0), (0, -1)):
                uu, vv = u + du, v + dv
                if 0 <= uu < width and 0 <= vv < height and z[vv][uu] is not None:
                    b = z[vv][uu]
                    if b - a > 0.03 and rng.random() < 0.6:
                        m = rng.uniform(0.1, 0.9)
                        out[v][u] = a * (1 - m) + b * m
                        break
    pts = []
    for v in range(height):
        for u in range(width):
            d = out[v][u]
            if d is None or rng.random() < 0.01:
                pts.append(None)
                continue
            d += rng.gauss(0.0, 0.0012 * (d / 0.4) ** 2)
            pts.append(((u - cx) / fx * d, (v - cy) / fy * d, d))
    return pts


def write_pcd(path, pts, width, height):
    with open(path, "w") as f:
        f.write("# .PCD v0.7 - kitpick bench/make_clouds.py\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n")
        f.write(f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {width * height}\nDATA ascii\n")
        for p in pts:
            f.write("nan nan nan\n" if p is None else f"{p[0]:.5f} {p[1]:.5f} {p[2]:.5f}\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--count", type=int, default=8, help="scenes (the sensors in turn)")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    for i in range(a.count):
        rng = random.Random(a.seed * 7919 + i)
        width, height, hfov = SENSORS[i % len(SENSORS)]
        boxes, g = scene(rng)
        r = rot(math.radians(rng.uniform(-6, 6)), math.radians(rng.uniform(-12, 4)))
        pts = render(rng, boxes, width, height, hfov, r)
        # Grasp frame: x along the top edge to the right, z into the container, y = z × x (down).
        truth = {
            "up": mul(r, [0.0, -1.0, 0.0]),
            "grasp_position": mul(r, list(g)),
            "grasp_x": mul(r, [1.0, 0.0, 0.0]),
            "grasp_z": mul(r, [0.0, 0.0, 1.0]),
        }
        name = f"scene{i:02d}_{width}x{height}"
        write_pcd(os.path.join(a.out, name + ".pcd"), pts, width, height)
        finite = [p for p in pts if p is not None]
        rng.shuffle(finite)
        write_pcd(os.path.join(a.out, name + "_unorganized.pcd"), finite, len(finite), 1)
        for n in (name, name + "_unorganized"):
            with open(os.path.join(a.out, n + ".truth.json"), "w") as f:
                json.dump(truth, f)
        print(f"{name}: {len(finite)} finite points")


if __name__ == "__main__":
    main()
