#!/usr/bin/env python3
"""kitpick's marker detector side by side with OpenCV's ArucoDetector
(CORNER_REFINE_SUBPIX, one thread) on the same seeded synthetic images.

    python3 bench/compare_opencv.py [--count N]

It builds kitpick, writes the images with `kitpick sim markers` (640x480 and
1280x720, six dictionaries), creates a venv with opencv-contrib-python-headless
under target/, runs both detectors on every image and prints recall, false
positives, corner RMS against ground truth and the median detection time
(image already decoded, fastest of a few runs on both sides; kitpick's is
its own `timing_ms.detect` with `--repeat`).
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
cv2.setNumThreads(1)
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


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=15, help="images per dictionary and size")
    args = ap.parse_args()
    subprocess.run(["cargo", "build", "--release", "-q"], cwd=ROOT, check=True)
    kp = os.path.join(ROOT, "target", "release", "kitpick")
    py = ensure_opencv()
    tmp = tempfile.mkdtemp(prefix="kitpick-markers-")
    print(f"{'set':28s} {'markers':>7s} | {'recall':>7s} {'FP':>3s} {'RMS px':>7s} {'ms':>6s} | {'recall':>7s} {'FP':>3s} {'RMS px':>7s} {'ms':>6s}")
    print(f"{'':28s} {'':7s} | {'kitpick':^27s} | {'OpenCV (SUBPIX, 1 thread)':^27s}")
    for (w, h) in [(640, 480), (1280, 720)]:
        for d in DICTS:
            folder = os.path.join(tmp, f"{d}_{w}x{h}")
            subprocess.run([kp, "sim", "markers", "--out", folder, "--dictionary", d, "--count", str(args.count), "--width", str(w), "--height", str(h), "--seed", "1000"], check=True, capture_output=True)
            truth = json.load(open(os.path.join(folder, "truth.json")))
            ours = []
            for im in truth["images"]:
                # Both sides: the fastest of three runs after a warm-up.
                o = subprocess.run([kp, "markers", "--image", os.path.join(folder, im["file"]), "--dictionary", d, "--json", "--repeat", "4"], capture_output=True, text=True, check=True)
                v = json.loads(o.stdout)
                ours.append({"file": im["file"], "ms": v["timing_ms"]["detect"], "markers": v["markers"]})
            cv = json.loads(subprocess.run([py, "-c", OPENCV, folder, d], capture_output=True, text=True, check=True).stdout)
            r1, f1, e1, total = score(truth, ours)
            r2, f2, e2, _ = score(truth, cv)
            t1 = statistics.median(x["ms"] for x in ours)
            t2 = statistics.median(x["ms"] for x in cv)
            print(f"{d + f' {w}x{h}':28s} {total:7d} | {r1 * 100:6.1f}% {f1:3d} {e1:7.3f} {t1:6.2f} | {r2 * 100:6.1f}% {f2:3d} {e2:7.3f} {t2:6.2f}")


if __name__ == "__main__":
    sys.exit(main())
