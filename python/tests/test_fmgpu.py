"""The Python package against the CLI on datasets_mini, on both backends.

Every figure is compared with what `fmgpu ... --json` prints for the same input on the same
backend: the package and the CLI run the same library code, so they must agree exactly
(the JSON text is parsed the same way on both sides). The CLI is target/release/fmgpu
(FMGPU_CLI overrides it); the GPU backend is whatever adapter wgpu finds (lavapipe on a
machine without a GPU), skipped with FMGPU_SKIP_GPU_TESTS=1.
"""

import json
import os
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

import fmgpu

ROOT = Path(__file__).resolve().parents[2]
MINI = ROOT / "datasets_mini"
CLI = Path(os.environ.get("FMGPU_CLI", ROOT / "target" / "release" / "fmgpu"))
LABELS = MINI / "labels.csv"
INPUT = MINI / "freeform" / "debate_01.bvh"

BACKENDS = [
    "cpu",
    pytest.param(
        "gpu",
        marks=pytest.mark.skipif(
            os.environ.get("FMGPU_SKIP_GPU_TESTS") == "1", reason="FMGPU_SKIP_GPU_TESTS=1"
        ),
    ),
]


def cli(*args, backend="cpu"):
    """Runs the CLI from the repository root; returns its stdout."""
    if not CLI.exists():
        pytest.fail(f"{CLI} not found: build it with `cargo build --release` (or set FMGPU_CLI)")
    env = dict(os.environ, NODEVICE_SELECT=os.environ.get("NODEVICE_SELECT", "1"))
    done = subprocess.run(
        [str(CLI), "--backend", backend, *map(str, args)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, f"fmgpu {' '.join(map(str, args))}: {done.stderr}"
    return done.stdout


@pytest.fixture(autouse=True)
def at_root(monkeypatch):
    # Libraries name their sources as the inputs were given: both sides give the same
    # relative paths from the repository root.
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("NODEVICE_SELECT", os.environ.get("NODEVICE_SELECT", "1"))


@pytest.fixture(scope="session")
def cli_library(tmp_path_factory):
    """The library `fmgpu index` builds, per backend."""
    made = {}

    def get(backend):
        if backend not in made:
            out = tmp_path_factory.mktemp(f"cli-{backend}") / "gestures.fmlib"
            cli("index", "datasets_mini/gestures", "--labels", "datasets_mini/labels.csv",
                "-o", out, "-q", backend=backend)
            made[backend] = out
        return made[backend]

    return get


def gesture_labels():
    """labels.csv's rows for datasets_mini/gestures (it labels other folders too)."""
    rows = [r.split(",") for r in LABELS.read_text().splitlines()[1:] if r]
    return {f: label for f, label in rows if f.startswith("gestures/")}


@pytest.mark.parametrize("backend", BACKENDS)
def test_build_writes_the_library_fmgpu_index_writes(backend, cli_library, tmp_path):
    out = tmp_path / "py.fmlib"
    lib = fmgpu.Library.build("datasets_mini/gestures", labels="datasets_mini/labels.csv",
                              backend=backend, out=out)
    assert out.read_bytes() == cli_library(backend).read_bytes()
    assert lib.backend == backend and lib.path == out
    assert len(lib) == len(lib.segments) > 0
    assert sorted(lib.labels) == sorted(set(gesture_labels().values()))
    assert all(s.startswith("datasets_mini/gestures/") for s in lib.sources)
    assert {s["phase"] for s in lib.segments} == {"active", "passive"}
    # Saved again, loaded again: the same library.
    lib.save(tmp_path / "again.fmlib")
    again = fmgpu.Library.load(tmp_path / "again.fmlib", backend="cpu")
    assert again.segments == lib.segments and again.sources == lib.sources


def test_build_in_memory_with_a_dict_of_labels(tmp_path):
    labels = {Path(f).name: label for f, label in gesture_labels().items()}
    lib = fmgpu.Library.build("datasets_mini/gestures", labels=labels, backend="cpu")
    assert lib.path is None
    assert sorted(lib.labels) == sorted(set(labels.values()))
    csv = fmgpu.Library.build("datasets_mini/gestures", labels="datasets_mini/labels.csv",
                              backend="cpu")
    assert lib.segments == csv.segments


@pytest.mark.parametrize("backend", BACKENDS)
def test_estimate_equals_the_cli(backend, cli_library):
    path = cli_library(backend)
    expected = json.loads(cli("estimate", INPUT, "--library", path, "--json", backend=backend))
    lib = fmgpu.Library.load(path, backend=backend)
    assert lib.estimate(INPUT) == expected
    # A Bvh read once gives the same records as its path.
    assert lib.estimate(fmgpu.read_bvh(INPUT)) == expected
    right = json.loads(cli("estimate", INPUT, "--library", path, "--json", "--hand", "right",
                           "--method", "mousas", backend=backend))
    assert lib.estimate(INPUT, hand="right", method="mousas") == right
    assert right[0]["segments"] and all(s["phase"] in ("active", "passive")
                                        for s in right[0]["segments"])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("transitions", ["local", "global"])
def test_synth_writes_the_file_fmgpu_synth_writes(backend, transitions, cli_library, tmp_path):
    path = cli_library(backend)
    cli("synth", INPUT, "--library", path, "-o", tmp_path / "cli.bvh",
        "--transitions", transitions, "--method", "mousas", backend=backend)
    lib = fmgpu.Library.load(path, backend=backend)
    out = lib.synth(INPUT, transitions=transitions, method="mousas")
    out.write_bvh(tmp_path / "py.bvh")
    assert (tmp_path / "py.bvh").read_bytes() == (tmp_path / "cli.bvh").read_bytes()

    source = fmgpu.read_bvh(INPUT)
    joints = len(out.joint_names)
    assert out.rotations.shape == (source.frames, joints, 4)
    assert out.rotations.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(out.rotations, axis=2), 1.0, atol=1e-5)
    assert out.hands == ["left", "right"] and set(out.joint_hands) == {"left", "right"}
    assert all(name in out.bvh.joint_names for name in out.joint_names)
    # The body channels are the input's.
    names = out.bvh.channel_names
    body = [i for i, n in enumerate(names) if n.split(".")[0] not in out.joint_names]
    index = {n: i for i, n in enumerate(source.channel_names)}
    np.testing.assert_array_equal(out.bvh.channels[:, body],
                                  source.channels[:, [index[names[i]] for i in body]])
    # The default method (per-frame) runs too, and differs from the paper's.
    frames = lib.synth(INPUT, transitions=transitions)
    assert frames.rotations.shape == out.rotations.shape
    assert not np.array_equal(frames.rotations, out.rotations)
    # Its per-frame confidence, summarised as `fmgpu synth --report` does.
    assert out.confidence == {}
    cli("synth", INPUT, "--library", path, "-o", tmp_path / "f.bvh", "--report",
        tmp_path / "r.json", "--transitions", transitions, backend=backend)
    report = json.loads((tmp_path / "r.json").read_text())
    assert sorted(frames.confidence) == ["left", "right"]
    for hand in report["hands"]:
        c = frames.confidence[hand["hand"]]
        assert c.shape == (source.frames,) and c.dtype == np.float32
        assert ((c >= 0) & (c <= 1)).all()
        assert c.mean() == pytest.approx(hand["confidence"]["mean"], abs=1e-6)
        assert (c < 1).mean() == pytest.approx(hand["confidence"]["low_share"], abs=1e-6)


def eval_inputs():
    """Two takes of every label: cross-validation on all 64 takes takes minutes."""
    seen, picked = {}, []
    for f in sorted((MINI / "gestures").glob("*.bvh")):
        label = f.name.split("_")[0]
        if seen.get(label, 0) < 2:
            seen[label] = seen.get(label, 0) + 1
            picked.append(f"datasets_mini/gestures/{f.name}")
    return picked


@pytest.mark.parametrize("backend", BACKENDS)
def test_eval_equals_the_cli(backend):
    files = eval_inputs()
    expected = json.loads(cli("eval", *files, "--labels", "datasets_mini/labels.csv", "--json",
                              "--no-oracle", "--only", "frames", backend=backend))
    got = fmgpu.eval(files, labels="datasets_mini/labels.csv", cv="file", backend=backend,
                     oracle=False, only=["frames"])
    # Everything but the wall-clock time of each stage.
    assert got.pop("stage_seconds") and expected.pop("stage_seconds")
    assert got == expected
    assert got["files"] == len(files) and got["methods"][0]["method"] == "frames"


def test_read_bvh_gives_the_motion_as_numpy():
    bvh = fmgpu.read_bvh(INPUT)
    text = INPUT.read_text()
    assert bvh.frames == int(text.split("Frames:")[1].split()[0])
    assert bvh.fps == pytest.approx(1 / float(text.split("Frame Time:")[1].split()[0]))
    assert bvh.channels.shape == (bvh.frames, text.count("CHANNELS") and len(bvh.channel_names))
    assert len(bvh.channel_names) == sum(int(line.split()[1]) for line in text.splitlines()
                                         if line.strip().startswith("CHANNELS"))
    first = [float(v) for v in text.split("Frame Time:")[1].splitlines()[1].split()]
    np.testing.assert_allclose(bvh.channels[0], first, rtol=1e-6)
    assert bvh.joint_names[0] == "Hips" and bvh.parents[0] is None


def test_errors_are_typed_and_name_the_file_and_line(tmp_path):
    bad = tmp_path / "bad.bvh"
    lines = INPUT.read_text().splitlines()
    lines[4] = "  OFFSETT 0 0 0"
    bad.write_text("\n".join(lines))
    with pytest.raises(fmgpu.BvhError, match=r"bad\.bvh: line 5, column \d+") as e:
        fmgpu.read_bvh(bad)
    assert isinstance(e.value, fmgpu.FmgpuError)
    with pytest.raises(fmgpu.BvhError, match="missing.bvh"):
        fmgpu.read_bvh(tmp_path / "missing.bvh")

    csv = tmp_path / "labels.csv"
    csv.write_text("file,label\na.bvh,one\njustonefield\n")
    with pytest.raises(fmgpu.LabelError, match=r"labels\.csv, line 3"):
        fmgpu.Library.build("datasets_mini/gestures", labels=csv, backend="cpu")

    not_lib = tmp_path / "x.fmlib"
    not_lib.write_bytes(b"not a library at all, not at all")
    with pytest.raises(fmgpu.LibraryError, match=r"x\.fmlib"):
        fmgpu.Library.load(not_lib, backend="cpu")
    with pytest.raises(ValueError, match="backend"):
        fmgpu.Library.load(not_lib, backend="tpu")


def test_estimate_errors(cli_library):
    lib = fmgpu.Library.load(cli_library("cpu"), backend="cpu")
    with pytest.raises(ValueError, match="hand"):
        lib.estimate(INPUT, hand="third")
    with pytest.raises(fmgpu.BvhError, match="nowhere.bvh"):
        lib.estimate("nowhere.bvh")


def test_backend_work_releases_the_gil(cli_library):
    # While an estimate runs in another thread, the main thread keeps running Python: its
    # longest pause stays well under the estimate's time (holding the GIL in Rust would
    # stop it for the whole call). Two at once give the records one alone gives.
    import time

    lib = fmgpu.Library.load(cli_library("cpu"), backend="cpu")
    start = time.perf_counter()
    alone = lib.estimate(INPUT)
    took = time.perf_counter() - start

    results = []
    threads = [threading.Thread(target=lambda: results.append(lib.estimate(INPUT)))
               for _ in range(2)]
    last, longest = time.perf_counter(), 0.0

    def tick():
        nonlocal last, longest
        now = time.perf_counter()
        longest, last = max(longest, now - last), now

    for t in threads:
        t.start()
        tick()
    while any(t.is_alive() for t in threads):
        tick()
    tick()
    for t in threads:
        t.join()
    assert results == [alone, alone]
    assert longest < took / 2, (longest, took)
