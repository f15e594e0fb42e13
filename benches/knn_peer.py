#!/usr/bin/env python3
"""The workload of `fmgpu bench knn` -- Q queries against R resident reference points of
48 values, the k nearest of each under squared Euclidean distance -- through faiss's exact
brute-force index (`IndexFlatL2`, BLAS-backed, all threads) and through fmgpu, on the same
data, in one run.

faiss expands |q - r|^2 = |q|^2 + |r|^2 - 2 q.r and takes the dot products from a matrix
product; fmgpu sums the squared differences directly. The script checks that the two agree
(the same neighbours, except where two references lie within float rounding of each other)
before printing throughput side by side.

Usage: python3 benches/knn_peer.py [--quick] [--repeat N] [--fmgpu PATH] [--backend B]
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
        import faiss  # noqa: F401
    except ImportError:
        print("installing faiss-cpu and numpy with pip ...", file=sys.stderr)
        subprocess.check_call([sys.executable, "-m", "pip", "install", "-q", "faiss-cpu", "numpy"])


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
    ap.add_argument("--quick", action="store_true", help="2,000 x 10,000 instead of 20,000 x 100,000")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of faiss (best and median shown)")
    ap.add_argument("--fmgpu", help="path of the fmgpu binary (default: target/release/fmgpu, built if missing)")
    ap.add_argument("--backend", default="auto", help="fmgpu --backend (auto runs GPU and CPU)")
    ap.add_argument("--k", type=int, default=10)
    args = ap.parse_args()

    ensure_packages()
    import numpy as np
    import faiss

    exe = fmgpu_binary(args.fmgpu)
    quick = ["--quick"] if args.quick else []
    k = ["--k", str(args.k)]
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "knn.f32")
        subprocess.check_call([exe, "bench", "knn", "--dump-data", data, "--backend", args.backend] + quick + k,
                              stderr=subprocess.DEVNULL)
        meta = json.load(open(data + ".json"))
        nq, nr, dim = meta["queries"], meta["references"], meta["dim"]
        raw = np.fromfile(data, dtype="<f4").reshape(nq + nr, dim)
        fm_idx = np.fromfile(data + ".knn.u32", dtype="<u4").reshape(nq, args.k).astype(np.int64)
    queries = np.ascontiguousarray(raw[:nq])
    refs = np.ascontiguousarray(raw[nq:])

    # faiss: exact search, the index built once (like fmgpu's resident references).
    t = time.perf_counter()
    index = faiss.IndexFlatL2(dim)
    index.add(refs)
    build = time.perf_counter() - t
    times = []
    for _ in range(max(1, args.repeat)):
        t = time.perf_counter()
        fa_dist, fa_idx = index.search(queries, args.k)
        times.append(time.perf_counter() - t)

    # Agreement, judged by exact (f64) distances: every reference fmgpu returns must be as
    # near as faiss's at the same rank, within rounding.
    q64, r64 = queries.astype(np.float64), refs.astype(np.float64)

    def exact(idx):
        return ((q64[:, None, :] - r64[idx]) ** 2).sum(axis=2)

    fm_exact, fa_exact = exact(fm_idx), exact(fa_idx)
    rel = np.abs(fm_exact - fa_exact) / np.maximum(fa_exact, 1e-12)
    same_lists = float((fm_idx == fa_idx).all(axis=1).mean())

    # fmgpu on the same data (same seed), timed by itself.
    out = subprocess.check_output([exe, "bench", "knn", "--json", "--backend", args.backend] + quick + k,
                                  stderr=subprocess.DEVNULL)
    report = json.loads(out)

    times.sort()
    fa_best, fa_med = times[0], times[len(times) // 2]
    pairs = nq * nr
    threads = faiss.omp_get_max_threads()
    print(f"workload: {nq} queries x {nr} references x {dim} dims, k = {args.k} ({pairs / 1e6:.0f} M distances)")
    print(f"agreement: identical neighbour lists for {100 * same_lists:.2f} % of queries; "
          f"largest relative gap between the exact distances at one rank: {rel.max():.1e}")
    print(f"{'engine':<46} {'queries/s':>10} {'M dist/s':>9} {'x faiss':>8}")
    print(f"{'faiss ' + faiss.__version__ + f' IndexFlatL2, {threads} threads':<46} "
          f"{nq / fa_med:>10.0f} {pairs / fa_med / 1e6:>9.1f} {1.0:>8.2f}   (best {fa_best:.3f} s; add {build:.3f} s)")
    for row in report["rows"]:
        name = f"fmgpu {row['backend']} (refs resident)"
        if row["backend"] == "gpu" and report.get("adapter"):
            name += f" on {report['adapter'].split(' (')[0]}"
        s = row["seconds_median"]
        print(f"{name:<46} {nq / s:>10.0f} {pairs / s / 1e6:>9.1f} {fa_med / s:>8.2f}   "
              f"(upload {row['upload_seconds']:.3f} s)")
    if rel.max() > 1e-4:
        sys.exit("fmgpu and faiss disagree beyond rounding")


if __name__ == "__main__":
    main()
