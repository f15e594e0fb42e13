"""Index an archive and synthesise fingers for it on Ray, timed against the CLI.

On one machine (a local Ray of --workers worker processes):

    fmgpu gen-dataset --out /tmp/rayarch --seed 1 --reps 60 --freeform 40
    cd /tmp/rayarch && python /path/to/fmgpu/python/examples/ray_archive.py \\
        gestures freeform --labels labels.csv --workers 2 --shards 4

On a cluster: the same command with --address ray://HEAD:10001 (or auto, from a node of the
cluster), the archive and --work on a filesystem every node sees at the same path.

The run does, and times, in this order:
  1. fmgpu.ray.index_archive: one Ray task per shard (fmgpu index --shard K/N), then the
     merge on the driver (fmgpu merge, which tunes the library);
  2. the CLI on the same archive: fmgpu index ... -o WORK/cli.fmlib (one process);
  3. fmgpu.ray.synth_archive over the free-form takes (or all inputs, --synth) against
     the merged library, and fmgpu synth on the same inputs;
and checks that the Ray results equal the CLI's byte for byte. It prints files/s for each.
"""

import argparse
import filecmp
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import ray

import fmgpu
import fmgpu.ray


def cli_binary(given):
    if given:
        return given
    found = shutil.which("fmgpu")
    if found:
        return found
    built = Path(__file__).resolve().parents[2] / "target" / "release" / "fmgpu"
    if built.exists():
        return str(built)
    sys.exit("no fmgpu binary: build it (cargo build --release) or give --cli PATH")


def run_cli(binary, backend, *args):
    t0 = time.perf_counter()
    done = subprocess.run([binary, "--backend", backend, *map(str, args)],
                          capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    # 3: done, but inputs were skipped (reported like the Ray run's).
    if done.returncode not in (0, 3):
        sys.exit(f"fmgpu {' '.join(map(str, args))} failed:\n{done.stderr}")
    return seconds


def same_tree(a, b):
    files = sorted(p.relative_to(a) for p in Path(a).rglob("*.bvh"))
    other = sorted(p.relative_to(b) for p in Path(b).rglob("*.bvh"))
    return files == other and all(filecmp.cmp(Path(a) / f, Path(b) / f, shallow=False)
                                  for f in files)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("inputs", nargs="+", help="BVH files or folders of the archive")
    ap.add_argument("--labels", help="labels CSV (file,label)")
    ap.add_argument("--label-regex", help="label from file names (first capture group)")
    ap.add_argument("--address", help="Ray cluster address (default: start a local Ray)")
    ap.add_argument("--workers", type=int, default=2,
                    help="CPUs of the local Ray (its worker processes); ignored with --address")
    ap.add_argument("--shards", type=int, default=None,
                    help="index shards (Ray tasks); default: the cluster's CPUs")
    ap.add_argument("--synth", nargs="*", default=None,
                    help="inputs to synthesise (default: the inputs whose path has 'freeform')")
    ap.add_argument("--backend", default="cpu", choices=["cpu", "gpu", "auto"])
    ap.add_argument("--work", default="ray-work", help="folder for the libraries and outputs")
    ap.add_argument("--cli", help="the fmgpu binary (default: on PATH, else target/release)")
    args = ap.parse_args()

    binary = cli_binary(args.cli)
    work = Path(args.work)
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    if args.address:
        ray.init(address=args.address)
    else:
        ray.init(num_cpus=args.workers, include_dashboard=False)
    print(f"Ray: {ray.cluster_resources().get('CPU', 0):g} CPUs "
          f"on {len(ray.nodes())} node(s)")

    labels = dict(labels=args.labels) if args.labels else (
        dict(label_regex=args.label_regex) if args.label_regex else {})
    r = fmgpu.ray.index_archive(args.inputs, work / "ray.fmlib", num_shards=args.shards,
                                backend=args.backend, **labels)
    label_args = (["--labels", args.labels] if args.labels else
                  ["--label-regex", args.label_regex] if args.label_regex else [])
    cli_s = run_cli(binary, args.backend, "index", *args.inputs, *label_args,
                    "-o", work / "cli.fmlib", "--quiet")
    same = (work / "ray.fmlib").read_bytes() == (work / "cli.fmlib").read_bytes()
    shard_s = [s["seconds"] for s in r["shards"]]
    print(f"index: {r['files']} files ({r['used']} used, {len(r['skipped'])} skipped), "
          f"{len(r['shards'])} shards of {min(shard_s):.2f}-{max(shard_s):.2f} s, "
          f"merge + tuning {r['merge']['seconds']:.2f} s")
    print(f"  Ray  {r['seconds']:7.2f} s  {r['files_per_s']:7.1f} files/s")
    print(f"  CLI  {cli_s:7.2f} s  {r['files'] / cli_s:7.1f} files/s")
    print(f"  libraries equal byte for byte: {same}")
    for s in r["skipped"]:
        print(f"  skipped {s['message']}")

    synth_in = args.synth if args.synth is not None else [
        p for p in args.inputs if "freeform" in p] or args.inputs
    s = fmgpu.ray.synth_archive(synth_in, work / "ray.fmlib", work / "ray-out",
                                num_tasks=args.shards, backend=args.backend)
    cli_s = run_cli(binary, args.backend, "synth", *synth_in, "--library", work / "ray.fmlib",
                    "-o", work / "cli-out")
    print(f"synth: {s['files']} files ({s['used']} written, {len(s['skipped'])} skipped), "
          f"{len(s['tasks'])} tasks")
    print(f"  Ray  {s['seconds']:7.2f} s  {s['files_per_s']:7.1f} files/s")
    print(f"  CLI  {cli_s:7.2f} s  {s['files'] / cli_s:7.1f} files/s")
    print(f"  outputs equal byte for byte: {same_tree(work / 'ray-out', work / 'cli-out')}")
    (work / "ray-report.json").write_text(json.dumps(
        {"index": {k: v for k, v in r.items()}, "synth": {k: v for k, v in s.items()
                                                          if k != "reports"}}, indent=1))
    ray.shutdown()


if __name__ == "__main__":
    main()
