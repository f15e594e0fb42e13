"""fmgpu.ray against the CLI on a small generated archive, on a local Ray of 2 workers.

The archive is `fmgpu gen-dataset --seed 3 --reps 3 --freeform 8` (24 gesture takes and 8
free-form takes) plus one truncated BVH file. Ray's tasks run the library code the CLI runs,
so the merged library must equal the one `fmgpu index` writes in one go byte for byte, and
every synthesised file the one `fmgpu synth` writes; the truncated file is skipped and
reported by both. A worker killed with SIGKILL in the middle of a task is retried by Ray and
the result is still complete and the same. The CLI is target/release/fmgpu (FMGPU_CLI
overrides it); everything runs on the CPU backend.
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import ray

import fmgpu
import fmgpu.ray

ROOT = Path(__file__).resolve().parents[2]
CLI = Path(os.environ.get("FMGPU_CLI", ROOT / "target" / "release" / "fmgpu"))
CORRUPT = "freeform/zz_truncated.bvh"


def cli(cwd, *args, ok=(0,)):
    if not CLI.exists():
        pytest.fail(f"{CLI} not found: build it with `cargo build --release` (or set FMGPU_CLI)")
    done = subprocess.run([str(CLI), "--backend", "cpu", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True)
    assert done.returncode in ok, f"fmgpu {' '.join(map(str, args))}: {done.stderr}"
    return done


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """The generated archive with one truncated file among the free-form takes."""
    root = tmp_path_factory.mktemp("archive")
    cli(root, "gen-dataset", "--out", root, "--seed", "3", "--reps", "3", "--freeform", "8")
    text = (root / "freeform" / "debate_01.bvh").read_text()
    (root / CORRUPT).write_text(text[: len(text) // 2])
    return root


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=200 * 1024**2,
             log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(autouse=True)
def in_archive(archive, monkeypatch):
    # Libraries name their sources as the paths were given: both sides give the same
    # relative paths from the archive's folder.
    monkeypatch.chdir(archive)


@pytest.fixture(scope="module")
def gestures_lib(archive):
    """The library synthesis runs against, built by the CLI from the gesture takes."""
    cli(archive, "index", "gestures", "--labels", "labels.csv", "-o", "gestures.fmlib")
    return "gestures.fmlib"


def outputs(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(Path(folder).rglob("*.bvh"))}


def test_index_shard_equals_cli_shard(archive):
    done = cli(archive, "index", "gestures", "freeform", "--labels", "labels.csv",
               "--shard", "2/3", "-o", "cli-part2.fmlib", "--errors", "cli-part2.json",
               ok=(0, 3))
    r = fmgpu.index_shard(["gestures", "freeform"], "py-part2.fmlib", shard=(2, 3),
                          labels="labels.csv", backend="cpu")
    assert Path("py-part2.fmlib").read_bytes() == Path("cli-part2.fmlib").read_bytes()
    errors = json.loads(Path("cli-part2.json").read_text())
    assert (r["used"], r["skipped"]) == (errors["used"], errors["skipped"])
    assert r["written"] and r["shard"] == "2/3" and r["inputs"] == 33, done.stdout


def test_index_archive_equals_one_go(archive, local_ray):
    cli(archive, "index", "gestures", "freeform", "--labels", "labels.csv", "-o", "one.fmlib",
        "--errors", "one.json", ok=(3,))
    r = fmgpu.ray.index_archive(["gestures", "freeform"], "ray.fmlib", num_shards=3,
                                labels="labels.csv", backend="cpu")
    assert Path("ray.fmlib").read_bytes() == Path("one.fmlib").read_bytes()
    errors = json.loads(Path("one.json").read_text())
    assert r["used"] == errors["used"] == 32
    assert r["skipped"] == errors["skipped"]
    assert [(s["path"], s["reason"]) for s in r["skipped"]] == [(CORRUPT, "malformed")]
    assert [s["shard"] for s in r["shards"]] == ["1/3", "2/3", "3/3"]
    assert sum(s["files"] for s in r["shards"]) == r["files"] == 33
    assert r["files_per_s"] > 0 and r["merge"]["tuned"] == ["left", "right"]
    assert not Path(".ray.fmlib.ray-parts").exists(), "the shard libraries are removed"


def test_synth_archive_equals_cli(archive, local_ray, gestures_lib):
    cli(archive, "synth", "freeform", "--library", gestures_lib, "-o", "cli-out",
        "--report", "cli-report.json", "--errors", "cli-errors.json", ok=(3,))
    r = fmgpu.ray.synth_archive("freeform", gestures_lib, "ray-out", num_tasks=2)
    want = outputs("cli-out")
    assert len(want) == 8 and CORRUPT.split("/")[1] not in want
    assert outputs("ray-out") == want
    assert r["reports"] == [dict(e, output=e["output"].replace("cli-out", "ray-out"))
                            for e in json.loads(Path("cli-report.json").read_text())]
    errors = json.loads(Path("cli-errors.json").read_text())
    assert r["used"] == errors["used"] == 8
    assert r["skipped"] == errors["skipped"]
    assert [(s["path"], s["reason"]) for s in r["skipped"]] == [(CORRUPT, "malformed")]
    assert [t["files"] for t in r["tasks"]] == [4, 5]

    # The binding on its own gives the same (the code each task runs).
    s = fmgpu.Library.load(gestures_lib, backend="cpu").synth_files("freeform", "py-out")
    assert outputs("py-out") == want
    assert s["skipped"] == r["skipped"] and s["used"] == 8
    assert s["reports"] == [dict(e, output=e["output"].replace("ray-out", "py-out"))
                            for e in r["reports"]]


def test_an_fmgpu_error_in_a_task_is_raised_as_itself(archive, local_ray):
    with pytest.raises(fmgpu.LabelError, match="missing.csv") as e:
        fmgpu.ray.index_archive("gestures", "never.fmlib", num_shards=2, labels="missing.csv")
    assert not isinstance(e.value, ray.exceptions.RayTaskError)
    with pytest.raises(fmgpu.LibraryError, match="nope.fmlib"):
        fmgpu.ray.synth_archive("freeform", "nope.fmlib", "never-out", num_tasks=2)
    assert not Path("never.fmlib").exists() and not Path("never-out").exists()


def _wait_for_attempt(status, task, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for p in status.glob(f"{task}.*.json"):
            return json.loads(p.read_text())
        time.sleep(0.002)
    pytest.fail(f"no attempt of {task} started within {timeout} s")


def _run_and_kill(task, run, status):
    """Runs `run` in a thread, SIGKILLs the worker of the first attempt of `task` as soon as
    it has started, and returns run's result once Ray has retried the task."""
    result = {}

    def target():
        try:
            result["r"] = run()
        except BaseException as e:  # reported by the assertion below
            result["error"] = e

    runner = threading.Thread(target=target)
    runner.start()
    first = _wait_for_attempt(status, task)
    os.kill(first["pid"], signal.SIGKILL)
    runner.join(timeout=300)
    assert not runner.is_alive(), "the run did not finish after the kill"
    assert "error" not in result, f"the run failed: {result.get('error')!r}"
    attempts = [json.loads(p.read_text()) for p in status.glob(f"{task}.*.json")]
    killed = [a for a in attempts if a["pid"] == first["pid"]]
    assert killed and "seconds" not in killed[0], "the kill came after the task had finished"
    retried = [a for a in attempts if a["pid"] != first["pid"]]
    assert retried and "seconds" in retried[0], f"no finished retry of {task}: {attempts}"
    return result["r"]


def test_killed_index_worker_is_retried(archive, local_ray, tmp_path):
    cli(archive, "index", "gestures", "freeform", "--labels", "labels.csv", "-o",
        "one-kill.fmlib", ok=(3,))
    status = tmp_path / "status"
    r = _run_and_kill("shard-2-of-2", lambda: fmgpu.ray.index_archive(
        ["gestures", "freeform"], "ray-kill.fmlib", num_shards=2, labels="labels.csv",
        backend="cpu", status_dir=status), status)
    assert r["used"] == 32 and len(r["skipped"]) == 1
    assert Path("ray-kill.fmlib").read_bytes() == Path("one-kill.fmlib").read_bytes()


def test_killed_synth_worker_is_retried(archive, local_ray, gestures_lib, tmp_path):
    cli(archive, "synth", "freeform", "--library", gestures_lib, "-o", "cli-out-kill",
        "--report", "cli-report-kill.json", ok=(3,))
    status = tmp_path / "status"
    r = _run_and_kill("synth-1", lambda: fmgpu.ray.synth_archive(
        "freeform", gestures_lib, "ray-out-kill", num_tasks=2, status_dir=status), status)
    assert r["used"] == 8
    assert outputs("ray-out-kill") == outputs("cli-out-kill")
    assert r["reports"] == [
        dict(e, output=e["output"].replace("cli-out-kill", "ray-out-kill"))
        for e in json.loads(Path("cli-report-kill.json").read_text())
    ]


def test_import_without_ray():
    code = (
        "import sys; sys.modules['ray'] = None\n"
        "import fmgpu, fmgpu.ray\n"
        "try:\n"
        "    fmgpu.ray.index_archive('x', 'y.fmlib')\n"
        "except ImportError as e:\n"
        "    print('ImportError:', e)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "needs Ray" in done.stdout
