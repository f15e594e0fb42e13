#!/usr/bin/env python3
"""Workload (a) of `fmgpu bench dtw` -- one query against 16,384 wrist-orientation
trajectories of 64 frames x 4 values -- through dtaidistance's parallel C DTW
(`dtw_ndim.distance_matrix_fast`) and through fmgpu, on the same data, in one run.

dtaidistance accumulates squared differences per frame (inner_dist "squared euclidean")
and returns the square root of the total; it knows nothing of quaternion signs. So fmgpu
runs with `--cost sqeuclid`, and its raw cost must equal dtaidistance's distance squared.
The script checks that (and the ranking) before printing throughput side by side.

Usage: python3 benches/dtaidistance_peer.py [--quick] [--repeat N] [--fmgpu PATH]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


def ensure_packages():
    try:
        import numpy  # noqa: F401
        import dtaidistance  # noqa: F401
    except ImportError:
        print("installing dtaidistance and numpy with pip ...", file=sys.stderr)
        subprocess.check_call([sys.executable, "-m", "pip", "install", "-q", "dtaidistance", "numpy"])


def fmgpu_binary(explicit):
    if explicit:
        return explicit
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = os.path.join(root, "target", "release", "fmgpu")
    if not os.path.exists(path):
        subprocess.check_call(["cargo", "build", "--release", "--bin", "fmgpu"], cwd=root)
    return path


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2,048 references instead of 16,384")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of each side (best and median shown)")
    ap.add_argument("--fmgpu", help="path of the fmgpu binary (default: target/release/fmgpu, built if missing)")
    ap.add_argument("--backend", default="auto", help="fmgpu --backend (auto runs GPU and CPU)")
    args = ap.parse_args()

    ensure_packages()
    import numpy as np
    import dtaidistance
    from dtaidistance import dtw, dtw_ndim

    exe = fmgpu_binary(args.fmgpu)
    quick = ["--quick"] if args.quick else []
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "wrists.f32")
        subprocess.check_call([exe, "bench", "dtw", "--cost", "sqeuclid", "--dump-data", data, "--backend", args.backend] + quick,
                              stderr=subprocess.DEVNULL)
        meta = json.load(open(data + ".json"))
        frames, dim, nref = meta["frames"], meta["dim"], meta["references"]
        raw = np.fromfile(data, dtype="<f4").reshape(1 + nref, frames, dim)
        fm_dist = np.fromfile(data + ".dist.f32", dtype="<f4").astype(np.float64)

    if not dtw.try_import_c(verbose=False):
        sys.exit("dtaidistance's C extension is not available; its pure-Python DTW is not a fair peer")
    series = [np.ascontiguousarray(raw[i], dtype=np.float64) for i in range(1 + nref)]
    cells = nref * frames * frames
    threads = os.environ.get("OMP_NUM_THREADS") or str(os.cpu_count())

    # dtaidistance: row 0 (the query) against rows 1..nref, parallel C (OpenMP).
    times = []
    d = None
    for _ in range(max(1, args.repeat)):
        t = time.perf_counter()
        d = dtw_ndim.distance_matrix_fast(series, ndim=dim, block=((0, 1), (1, 1 + nref)), compact=True, parallel=True)
        times.append(time.perf_counter() - t)
    d = np.asarray(d, dtype=np.float64).ravel()
    assert d.shape[0] == nref, d.shape

    # Agreement: fmgpu's raw squared-Euclidean DTW cost = dtaidistance's distance².
    dd = d * d
    rel = np.abs(fm_dist - dd) / np.maximum(np.abs(dd), 1e-12)
    same_argmin = int(np.argmin(fm_dist)) == int(np.argmin(dd))
    top = 10
    fm_top = list(np.argsort(fm_dist, kind="stable")[:top])
    dt_top = list(np.argsort(dd, kind="stable")[:top])

    # fmgpu on the same data (same seed), timed by itself.
    out = subprocess.check_output([exe, "bench", "dtw", "--workload", "a", "--cost", "sqeuclid", "--json",
                                   "--repeat", str(max(3, args.repeat * 3)), "--backend", args.backend] + quick,
                                  stderr=subprocess.DEVNULL)
    report = json.loads(out)

    times.sort()
    dt_best, dt_med = times[0], times[len(times) // 2]
    print(f"workload (a): 1 query x {nref} references x {frames} frames x {dim} dims = {cells / 1e6:.1f} M cells")
    print(f"agreement: max relative difference of fmgpu's cost vs dtaidistance's distance^2: {rel.max():.2e}; "
          f"same nearest reference: {same_argmin}; same top-{top}: {fm_top == dt_top}")
    print(f"{'engine':<44} {'M cells/s (median)':>19} {'best':>9} {'x dtaidistance':>15}")
    print(f"{'dtaidistance ' + dtaidistance.__version__ + f' distance_matrix_fast, {threads} threads':<44} "
          f"{cells / dt_med / 1e6:>19.1f} {cells / dt_best / 1e6:>9.1f} {1.0:>15.2f}")
    for row in report["rows"]:
        name = f"fmgpu {row['backend']} (refs resident)"
        if row["backend"] == "gpu" and report.get("adapter"):
            name += f" on {report['adapter'].split(' (')[0]}"
        med = row["cells_per_s"] / 1e6
        best = row["cells"] / row["seconds_best"] / 1e6
        print(f"{name:<44} {med:>19.1f} {best:>9.1f} {med / (cells / dt_med / 1e6):>15.2f}")
        if row.get("cells_per_s_with_upload"):
            w = row["cells_per_s_with_upload"] / 1e6
            print(f"{'  ... with the reference upload':<44} {w:>19.1f} {'':>9} {w / (cells / dt_med / 1e6):>15.2f}")
    ok = rel.max() < 1e-4 and same_argmin
    if not ok:
        sys.exit("fmgpu and dtaidistance disagree")


if __name__ == "__main__":
    main()
