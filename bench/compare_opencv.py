#!/usr/bin/env python3
"""kitpick's marker detector side by side with OpenCV's ArucoDetector
(CORNER_REFINE_SUBPIX) on the same seeded synthetic images, both on one
thread or both on all cores (`--threads 0`: kitpick's rayon pool and
OpenCV's default threads).

    python3 bench/compare_opencv.py [--count N] [--threads N] [--source sim opencv apriltag]

It builds kitpick, creates a venv with opencv-contrib-python-headless under
target/, runs both detectors on every image and prints recall, false
positives, corner RMS against ground truth and the median detection time
(image already decoded, fastest of a few runs on both sides; kitpick's is
its own `timing_ms.detect` with `--repeat`). Three sources of images with
ground truth:

- `sim`: kitpick's own generator (`kitpick sim markers`, 640x480 and
  1280x720, six dictionaries);
- `opencv`: markers drawn by OpenCV (`generateImageMarker`) and warped by
  `warpPerspective` onto cluttered backgrounds with blur, noise and low
  contrast, by the venv's Python: no kitpick code involved;
- `apriltag`: the real AprilTag photos in ../shared/data/fiducials (their
  published ground truth corners; KITPICK_SHARED_DATA overrides the folder).

`kitpick bench markers --source shared` scores kitpick against OpenCV's
detections on all the shared photos.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import venv

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV = os.path.join(ROOT, "target", "opencv-venv")
DICTS = ["aruco_4x4_50", "aruco_5x5_100", "aruco_6x6_250", "aruco_7x7_1000", "aruco_original", "apriltag_36h11"]

OPENCV = r"""
import sys, json, time, cv2
if int(sys.argv[3]) > 0:
    cv2.setNumThreads(int(sys.argv[3]))
A = cv2.aruco
names = {"aruco_original": "DICT_ARUCO_ORIGINAL", "apriltag_36h11": "DICT_APRILTAG_36h11"}
folder, dname = sys.argv[1], sys.argv[2]
cvname = names.get(dname, "DICT_" + dname.replace("aruco_", "").upper())
p = A.DetectorParameters()
p.cornerRefinementMethod = A.CORNER_REFINE_SUBPIX
det = A.ArucoDetector(A.getPredefinedDictionary(getattr(A, cvname)), p)
truth = json.load(open(folder + "/truth.json"))
out = []
for im in truth["images"]:
    img = cv2.imread(folder + "/" + im["file"], cv2.IMREAD_GRAYSCALE)
    det.detectMarkers(img)
    ts = []
    for _ in range(3):
        t = time.perf_counter(); c, ids, _ = det.detectMarkers(img); ts.append((time.perf_counter() - t) * 1e3)
    ids = [] if ids is None else ids.ravel().tolist()
    out.append({"file": im["file"], "ms": min(ts), "markers": [{"id": i, "corners": cc.reshape(4, 2).tolist()} for i, cc in zip(ids, c)]})
print(json.dumps(out))
"""


# Markers drawn and warped by OpenCV itself (an independent generator).
OPENCV_GEN = r"""
import sys, json, cv2, numpy as np
A = cv2.aruco
names = {"aruco_original": "DICT_ARUCO_ORIGINAL", "apriltag_36h11": "DICT_APRILTAG_36h11"}
folder, dname, w, h, count, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
d = A.getPredefinedDictionary(getattr(A, names.get(dname, "DICT_" + dname.replace("aruco_", "").upper())))
n_ids = d.bytesList.shape[0]
bits = d.markerSize
rng = np.random.default_rng(seed)
images = []
for i in range(count):
    yy, xx = np.mgrid[0:h, 0:w]
    img = 120 + 60 * np.sin(xx / rng.uniform(80, 300) + rng.uniform(0, 6)) * np.cos(yy / rng.uniform(80, 300))
    for _ in range(30):  # clutter: rectangles and lines
        x0, y0 = int(rng.uniform(0, w)), int(rng.uniform(0, h))
        s = int(rng.uniform(5, 60))
        cv2.rectangle(img, (x0, y0), (x0 + s, y0 + int(s * rng.uniform(0.3, 2))), float(rng.uniform(0, 255)), -1 if rng.random() < 0.6 else 2)
    markers = []
    placed = []
    for _ in range(int(rng.integers(1, 5))):
        side = rng.uniform(16, min(w, h) / 3)
        cx, cy = rng.uniform(side, w - side), rng.uniform(side, h - side)
        if any(abs(cx - px) < (side + ps) * 0.8 and abs(cy - py) < (side + ps) * 0.8 for px, py, ps in placed):
            continue
        placed.append((cx, cy, side))
        mid = int(rng.integers(0, n_ids))
        cell = 20
        S = (bits + 2) * cell
        m = A.generateImageMarker(d, mid, S, borderBits=1)
        q = cell  # one cell of white quiet zone
        src_img = np.full((S + 2 * q, S + 2 * q), 255, np.uint8)
        src_img[q:q + S, q:q + S] = m
        # Random perspective: corners of a square, each moved by up to 18 % of the side.
        ang = rng.uniform(0, 2 * np.pi)
        sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * side / 2
        R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        dst_black = sq @ R.T + [cx, cy] + rng.uniform(-0.18, 0.18, (4, 2)) * side
        # Pixel convention: centre of the top-left pixel = (0, 0); the black square spans [q-0.5, q+S-0.5].
        src_black = np.array([[q - 0.5, q - 0.5], [q + S - 0.5, q - 0.5], [q + S - 0.5, q + S - 0.5], [q - 0.5, q + S - 0.5]], np.float32)
        H = cv2.getPerspectiveTransform(src_black, dst_black.astype(np.float32))
        contrast = rng.uniform(0.35, 1.0)
        lo = rng.uniform(0, 60)
        warped = cv2.warpPerspective(src_img.astype(np.float32) * contrast + lo, H, (w, h), flags=cv2.INTER_AREA if side < S else cv2.INTER_LINEAR, borderValue=-1)
        mask = cv2.warpPerspective(np.ones_like(src_img, np.float32), H, (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
        img = img * (1 - mask) + np.where(warped < 0, img, warped) * mask
        markers.append({"id": mid, "corners": dst_black.tolist()})
    sigma = rng.uniform(0, 1.2)
    if sigma > 0.3:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    img = img + rng.normal(0, rng.uniform(0, 5), img.shape)
    f = f"{dname}_{i:05d}.png"
    cv2.imwrite(folder + "/" + f, np.clip(img, 0, 255).astype(np.uint8))
    images.append({"file": f, "markers": markers})
json.dump({"images": images}, open(folder + "/truth.json", "w"))
"""


def apriltag_truth(folder):
    """The shared AprilTag photos (linked into `folder`) with their ground truth in truth.json."""
    shared = os.environ.get("KITPICK_SHARED_DATA", os.path.join(ROOT, "..", "shared", "data"))
    src = os.path.join(shared, "fiducials", "apriltag")
    if not os.path.isdir(src):
        print(f"notice: {src} not found, the apriltag source is skipped")
        return False
    os.makedirs(folder, exist_ok=True)
    images = []
    for f in sorted(os.listdir(src)):
        if not f.endswith(".jpg"):
            continue
        os.symlink(os.path.join(src, f), os.path.join(folder, f))
        markers = []
        for line in open(os.path.join(src, f[:-4] + ".txt")):
            if not line.strip():
                continue
            tid, rest = line.split(",", 1)
            pts = [[float(v) - 0.5 for v in p.strip(" ()\n").split()] for p in rest.split("),")]
            # apriltag corner j is OpenCV corner (1 - j) mod 4.
            markers.append({"id": int(tid), "corners": [pts[1], pts[0], pts[3], pts[2]]})
        images.append({"file": f, "markers": markers})
    json.dump({"images": images}, open(os.path.join(folder, "truth.json"), "w"))
    return True


def ensure_opencv():
    py = os.path.join(VENV, "bin", "python")
    if not os.path.exists(py):
        venv.create(VENV, with_pip=True)
    if subprocess.run([py, "-c", "import cv2"], capture_output=True).returncode != 0:
        subprocess.run([py, "-m", "pip", "install", "-q", "opencv-contrib-python-headless"], check=True)
    return py


def score(truth, dets):
    """Recall, false positives, squared corner error sum, corner count."""
    found = fp = n = 0
    sq = 0.0
    for t_img, d_img in zip(truth["images"], dets):
        used = [False] * len(d_img["markers"])
        for t in t_img["markers"]:
            for i, d in enumerate(d_img["markers"]):
                if used[i] or d["id"] != t["id"]:
                    continue
                if all(abs(a[0] - b[0]) < 3 and abs(a[1] - b[1]) < 3 for a, b in zip(d["corners"], t["corners"])):
                    used[i] = True
                    found += 1
                    for a, b in zip(d["corners"], t["corners"]):
                        sq += (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2
                        n += 1
                    break
        fp += used.count(False)
    total = sum(len(t["markers"]) for t in truth["images"])
    return found / max(total, 1), fp, (sq / max(n, 1)) ** 0.5, total


def compare(kp, py, folder, d, label, threads):
    truth = json.load(open(os.path.join(folder, "truth.json")))
    ours = []
    for im in truth["images"]:
        # Both sides: the fastest of three runs after a warm-up.
        o = subprocess.run([kp, "markers", "--image", os.path.join(folder, im["file"]), "--dictionary", d, "--json", "--repeat", "4"], capture_output=True, text=True, check=True, env=threads_env(threads))
        v = json.loads(o.stdout)
        ours.append({"file": im["file"], "ms": v["timing_ms"]["detect"], "markers": v["markers"]})
    cv = json.loads(subprocess.run([py, "-c", OPENCV, folder, d, str(threads)], capture_output=True, text=True, check=True).stdout)
    r1, f1, e1, total = score(truth, ours)
    r2, f2, e2, _ = score(truth, cv)
    t1 = statistics.median(x["ms"] for x in ours)
    t2 = statistics.median(x["ms"] for x in cv)
    print(f"{label:34s} {total:7d} | {r1 * 100:6.1f}% {f1:3d} {e1:7.3f} {t1:6.2f} | {r2 * 100:6.1f}% {f2:3d} {e2:7.3f} {t2:6.2f}", flush=True)
    return [x["ms"] for x in ours], [x["ms"] for x in cv]


def threads_env(threads):
    """kitpick's environment: its rayon pool of `threads` (0: all cores)."""
    env = dict(os.environ)
    env.pop("RAYON_NUM_THREADS", None)
    if threads > 0:
        env["RAYON_NUM_THREADS"] = str(threads)
    return env


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=15, help="images per dictionary and size")
    ap.add_argument("--threads", type=int, default=1, help="threads on both sides (0: all cores, OpenCV's default)")
    ap.add_argument("--source", nargs="+", default=["sim", "opencv", "apriltag"], choices=["sim", "opencv", "apriltag"])
    args = ap.parse_args()
    subprocess.run(["cargo", "build", "--release", "-q"], cwd=ROOT, check=True)
    kp = os.path.join(ROOT, "target", "release", "kitpick")
    py = ensure_opencv()
    tmp = tempfile.mkdtemp(prefix="kitpick-markers-")
    print(f"{'set':34s} {'markers':>7s} | {'recall':>7s} {'FP':>3s} {'RMS px':>7s} {'ms':>6s} | {'recall':>7s} {'FP':>3s} {'RMS px':>7s} {'ms':>6s}")
    on = "1 thread" if args.threads == 1 else ("all cores" if args.threads == 0 else f"{args.threads} threads")
    print(f"{'':34s} {'':7s} | {'kitpick, ' + on:^27s} | {'OpenCV (SUBPIX, ' + on + ')':^27s}")
    times = ([], [])
    for source in args.source:
        if source == "apriltag":
            folder = os.path.join(tmp, "apriltag")
            if apriltag_truth(folder):
                for acc, t in zip(times, compare(kp, py, folder, "apriltag_36h11", "apriltag photos (ground truth)", args.threads)):
                    acc.extend(t)
            continue
        for (w, h) in [(640, 480), (1280, 720)]:
            for d in DICTS:
                folder = os.path.join(tmp, f"{source}_{d}_{w}x{h}")
                if source == "sim":
                    subprocess.run([kp, "sim", "markers", "--out", folder, "--dictionary", d, "--count", str(args.count), "--width", str(w), "--height", str(h), "--seed", "1000"], check=True, capture_output=True)
                else:
                    os.makedirs(folder)
                    subprocess.run([py, "-c", OPENCV_GEN, folder, d, str(w), str(h), str(args.count), str(7 + DICTS.index(d))], check=True)
                for acc, t in zip(times, compare(kp, py, folder, d, f"{source} {d} {w}x{h}", args.threads)):
                    acc.extend(t)
    if times[0]:
        print(f"median over all {len(times[0])} images: kitpick {statistics.median(times[0]):.2f} ms, OpenCV {statistics.median(times[1]):.2f} ms")


if __name__ == "__main__":
    sys.exit(main())
