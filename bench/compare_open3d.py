#!/usr/bin/env python3
"""Time Open3D's iterative plane segmentation and kitpick's whole `locate`
pipeline on the same PCD files, in the same run, and print the ratio.

    python3 bench/compare_open3d.py            # makes its own venv with open3d
    python3 bench/compare_open3d.py FILE.pcd   # other clouds

Without arguments it writes two simulated shelf clouds with kitpick itself
(224x171 hand ToF, 640x480) and also uses the real PCL scans from
../shared/data/pointclouds/pcl when present. Open3D runs `segment_plane`
iteratively (6 planes, distance 1 cm, 3 points, 100 iterations each,
removing inliers), single-threaded: with OMP_NUM_THREADS=2 it was no faster
on the 2-core VM (scene01: fastest 57.4-58.1 ms against 58.0-58.2 ms).

Both sides are timed warm: each runs its own work untimed for WARMUP_S
seconds first, in the process that is timed. A host's clock can need tens of
milliseconds of sustained load to rise; Open3D's import alone gives it that,
while kitpick's five calls in a fresh process take about 25 ms and ran cold
(on the 2-core VM its calls 3-5 took 6.5-8.2 ms cold against 4.5-5.5 ms after
0.3 s of load).

The two sides take turns: each of 3 rounds runs one Open3D process, then one
kitpick process, so both see the host in the same minute (its speed swings by
up to 1.8x within minutes, and a slow spell that fell on one side only would
move the ratio). Figures, the median over the rounds:
- open3d: the fastest of 5 timed runs (and their median);
- kitpick: the fastest of 5 timed calls (`kitpick bench locate --warmup`,
  all cores, `timing_ms.total`, file already parsed);
- ratio: each round's Open3D fastest over its kitpick fastest, with the
  lowest and highest round beside it;
- steal: the share of the run's CPU time the hypervisor gave to others
  (/proc/stat), where the host reports it;
- kitpick cold: the fastest of the first 5 calls of a fresh process
  (`kitpick locate --repeat 5`), as a robot's first cloud after idling sees it.

Open3D's wheel needs libusb and libgomp: on Debian `apt-get install libusb-1.0-0 libgomp1`.
"""
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import venv

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV = os.path.join(ROOT, "target", "bench-venv")
WARMUP_S = 1.0
PROCESSES = 3


def ensure_open3d():
    py = os.path.join(VENV, "bin", "python")
    if not os.path.exists(py):
        venv.create(VENV, with_pip=True)
    if subprocess.run([py, "-c", "import open3d"], capture_output=True).returncode != 0:
        subprocess.run([py, "-m", "pip", "install", "-q", "open3d"], check=True)
    check = subprocess.run([py, "-c", "import open3d"], capture_output=True, text=True)
    if check.returncode != 0:
        last = check.stderr.strip().splitlines()[-1] if check.stderr.strip() else "unknown error"
        raise SystemExit(f"open3d does not import ({last}); on Debian: apt-get install libusb-1.0-0 libgomp1")
    return py


O3D = r"""
import sys, time, json, os
os.environ["OMP_NUM_THREADS"] = "1"
import open3d as o3d
o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
pcd = o3d.io.read_point_cloud(sys.argv[1], remove_nan_points=True, remove_infinite_points=True)
def run():
    p = pcd
    t = time.perf_counter()
    for _ in range(6):
        if len(p.points) < 3:
            break
        _, idx = p.segment_plane(distance_threshold=0.01, ransac_n=3, num_iterations=100)
        p = p.select_by_index(idx, invert=True)
    return (time.perf_counter() - t) * 1e3
start = time.perf_counter()
while time.perf_counter() - start < float(sys.argv[2]):
    run()
times = sorted(run() for _ in range(5))
print(json.dumps({"points": len(pcd.points), "fastest": times[0], "median": times[2]}))
"""


def open3d_run(py, path):
    out = subprocess.run([py, "-c", O3D, path, str(WARMUP_S)], capture_output=True, text=True, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return json.loads(out.stdout)


def kitpick_warm_ms(binary, path):
    threads = str(os.cpu_count() or 1)
    cmd = [binary, "bench", "locate", "--source", path, "--threads", threads, "--repeat", "5", "--warmup", str(WARMUP_S), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"kitpick failed on {path}: {out.stderr.strip()}")
    return json.loads(out.stdout)["groups"][0]["total"]["fastest_ms"]


def cpu_jiffies():
    """(steal, all) jiffies of all CPUs so far, or None without /proc/stat."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    # user nice system idle iowait irq softirq steal (guest time is inside user).
    return (fields[7], sum(fields[:8])) if len(fields) >= 8 else None


def steal_share(before, after):
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])


def kitpick_cold_ms(binary, path):
    runs = []
    for _ in range(PROCESSES):
        out = subprocess.run([binary, "locate", "--cloud", path, "--json", "--repeat", "5"], capture_output=True, text=True)
        if out.returncode not in (0, 3):
            raise SystemExit(f"kitpick failed on {path}: {out.stderr.strip()}")
        runs.append(json.loads(out.stdout)["timing_ms"]["total"])
    return statistics.median(runs)


def main():
    subprocess.run(["cargo", "build", "--release", "-q"], cwd=ROOT, check=True)
    binary = os.path.join(ROOT, "target", "release", "kitpick")
    files = sys.argv[1:]
    if not files:
        tmp = tempfile.mkdtemp(prefix="kitpick-o3d-")
        for name, extra in [("sim_tof_224x171.pcd", []), ("sim_640x480.pcd", ["--vga"])]:
            path = os.path.join(tmp, name)
            subprocess.run([binary, "locate", "--demo", "--seed", "1", *extra, "--save-cloud", path], check=True, capture_output=True)
            files.append(path)
        shared = os.environ.get("KITPICK_SHARED_DATA", os.path.join(ROOT, "..", "shared", "data"))
        for name in ["table_scene_mug_stereo_textured.pcd", "milk_cartoon_all_small_clorox.pcd"]:
            p = os.path.join(shared, "pointclouds", "pcl", name)
            if os.path.exists(p):
                files.append(p)
    py = ensure_open3d()
    print(f"{'cloud':32s} {'points':>7s} {'open3d ms':>10s} {'(median)':>9s} {'kitpick ms':>11s} {'ratio':>7s} {'(rounds)':>13s} {'steal':>6s} {'kitpick cold':>13s}")
    for f in files:
        o3d, kp, ratios = [], [], []
        before = cpu_jiffies()
        for _ in range(PROCESSES):
            o = open3d_run(py, f)
            k = kitpick_warm_ms(binary, f)
            o3d.append(o)
            kp.append(k)
            ratios.append(o["fastest"] / k)
        steal = steal_share(before, cpu_jiffies())
        fastest = statistics.median(o["fastest"] for o in o3d)
        median = statistics.median(o["median"] for o in o3d)
        cold = kitpick_cold_ms(binary, f)
        rounds = f"{min(ratios):.1f}-{max(ratios):.1f}x"
        steal = "n/a" if steal is None else f"{100 * steal:.1f}%"
        print(f"{os.path.basename(f):32s} {o3d[0]['points']:7d} {fastest:10.1f} {median:9.1f} {statistics.median(kp):11.2f} {statistics.median(ratios):6.1f}x {rounds:>13s} {steal:>6s} {cold:11.2f}ms")


if __name__ == "__main__":
    main()
