"""Archives on Ray: ``fmgpu index --shard K/N`` + ``fmgpu merge``, and ``fmgpu synth``, as
Ray tasks.

Each task runs the same library code the CLI runs (``fmgpu.index_shard``,
``Library.synth_jobs``), with its skip-and-report behaviour: a file that cannot be used is
reported with its reason and never costs the others. A worker that dies mid-task (killed,
out of memory, its node lost) is retried by Ray (``max_retries``), and a retried task gives
the same result: shard libraries are written to a work file that is renamed into place
when finished (a retry resumes it, as ``index --resume`` does), and every synthesised BVH
is written atomically, so a re-run overwrites it with the same bytes.

Works with ``ray.init()`` on one machine and ``ray.init(address=...)`` on a cluster. On a
cluster, inputs, labels, the library and the outputs must be on a filesystem every node
sees at the same path (NFS, Lustre, a mounted bucket), fmgpu must be installed on every
node, and relative paths are taken from the driver's working directory, which must have
the same path on the nodes (absolute paths avoid the question). Libraries name their
sources as the paths were given, so give the paths the one-go CLI run would be given to
get its library byte for byte.

Ray is imported when a function here is called, so ``import fmgpu`` works without it.

Example::

    import ray, fmgpu.ray
    ray.init()                                  # or ray.init(address="ray://head:10001")
    r = fmgpu.ray.index_archive("archive/", "archive.fmlib", num_shards=8,
                                labels="archive/labels.csv", backend="cpu")
    print(r["used"], len(r["skipped"]), r["files_per_s"])
    s = fmgpu.ray.synth_archive("bodies/", "archive.fmlib", "out/", num_tasks=8)
"""

import json
import os
import shutil
import socket
import time
from contextlib import contextmanager
from typing import Any, Dict, List, Optional, Sequence, Union

import fmgpu

__all__ = ["index_archive", "synth_archive"]

PathLike = Union[str, "os.PathLike[str]"]


def _ray():
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "fmgpu.ray needs Ray: pip install 'ray==2.60.0' (or ray[default])"
        ) from e
    if not ray.is_initialized():
        raise RuntimeError(
            "fmgpu.ray: call ray.init() (one machine) or ray.init(address=...) (a cluster) first"
        )
    return ray


def _paths(paths) -> List[str]:
    if isinstance(paths, (str, os.PathLike)):
        return [os.fspath(paths)]
    return [os.fspath(p) for p in paths]


@contextmanager
def _in_dir(cwd: str):
    # Relative paths are the driver's: a worker process has its own working directory.
    old = os.getcwd()
    os.chdir(cwd)
    try:
        yield
    finally:
        os.chdir(old)


def _mark(status_dir: Optional[str], task: str, record: Dict[str, Any]) -> None:
    """One JSON file per task attempt under ``status_dir`` (written whole, by rename), so
    a run can be watched from outside: which worker (host, pid) runs which part, since
    when, and how long it took once done."""
    if status_dir is None:
        return
    os.makedirs(status_dir, exist_ok=True)
    path = os.path.join(status_dir, f"{task}.{record['host']}.{record['pid']}.json")
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(record, f)
    os.replace(tmp, path)


def _run_task(task: str, cwd: str, status_dir: Optional[str], work):
    record = {"task": task, "host": socket.gethostname(), "pid": os.getpid(),
              "started": time.time()}
    _mark(status_dir, task, record)
    start = time.perf_counter()
    with _in_dir(cwd):
        result = work()
    record["seconds"] = time.perf_counter() - start
    _mark(status_dir, task, record)
    return result, {k: record[k] for k in ("host", "pid", "seconds")}


def _index_shard_task(paths, part, shard, options, cwd, status_dir):
    task = f"shard-{shard[0]}-of-{shard[1]}"
    # resume=True: a retry after the worker died continues the shard's work file and
    # writes the library an uninterrupted run writes.
    return _run_task(task, cwd, status_dir, lambda: fmgpu.index_shard(
        paths, part, shard=shard, resume=True, **options))


def _synth_task(index, jobs, library, backend, options, cwd, status_dir):
    def work():
        lib = fmgpu.Library.load(library, backend=backend)
        return lib.synth_jobs(jobs, **options)
    return _run_task(f"synth-{index}", cwd, status_dir, work)


def _remote(ray, fn, max_retries: int, num_cpus: float):
    # Retries are for system failures (a worker or node lost); an fmgpu error (bad labels,
    # a library that cannot be read) is the same on every try and is raised at once.
    return ray.remote(max_retries=max_retries, retry_exceptions=False, num_cpus=num_cpus)(fn)


def _get(ray, refs):
    """The tasks' results; an fmgpu error in a task (the same on every try, so not retried)
    is raised as itself, its message naming the file and line, not wrapped in Ray's."""
    try:
        return ray.get(refs)
    except ray.exceptions.RayTaskError as e:
        if isinstance(e.cause, fmgpu.FmgpuError):
            raise e.cause from None
        raise


def _default_parts(ray) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def index_archive(
    paths: Union[PathLike, Sequence[PathLike]],
    out: PathLike,
    num_shards: Optional[int] = None,
    *,
    labels: Any = None,
    label_regex: Optional[str] = None,
    hand: str = "both",
    backend: str = "cpu",
    hand_map: Optional[PathLike] = None,
    tune: bool = True,
    batch_mb: int = 32,
    max_retries: int = 3,
    num_cpus: float = 1,
    parts_dir: Optional[PathLike] = None,
    keep_parts: bool = False,
    status_dir: Optional[PathLike] = None,
) -> Dict[str, Any]:
    """Indexes an archive into the library ``out`` with one Ray task per shard, then merges
    the shards on the driver: the library ``fmgpu index PATHS -o out`` writes, byte for byte
    (given the same paths and the same backend for the tuning).

    Each task is ``fmgpu index PATHS --shard K/N -o PART`` (``fmgpu.index_shard``) into
    ``parts_dir`` (default: a hidden folder beside ``out``, removed after the merge unless
    ``keep_parts``); the merge is ``fmgpu merge`` (``fmgpu.merge_libraries``), tuned unless
    ``tune=False``. ``num_shards`` defaults to the cluster's CPUs; ``num_cpus`` is what Ray
    reserves per task. ``status_dir``: a folder where every task attempt writes a JSON file
    (host, pid, start, seconds) to watch the run by.

    Returns a dict: ``output``, ``files`` (inputs found), ``used``, ``skipped`` (path, reason,
    message, in input order, as ``fmgpu index --errors`` writes them), ``shards`` (per shard:
    ``shard``, ``files``, ``used``, ``skipped``, ``segments``, ``written``, ``host``, ``pid``,
    ``seconds``), ``merge`` (``sources``, ``segments``, ``tuned``, ``seconds``),
    ``segments``, ``seconds`` and ``files_per_s``.

    >>> ray.init(num_cpus=2)
    >>> r = fmgpu.ray.index_archive("archive/", "archive.fmlib", num_shards=4,
    ...                             labels="archive/labels.csv")
    >>> r["used"], [(s["path"], s["reason"]) for s in r["skipped"]], r["files_per_s"]
    """
    ray = _ray()
    t0 = time.perf_counter()
    given = _paths(paths)
    out = os.fspath(out)
    n = num_shards if num_shards is not None else _default_parts(ray)
    if n < 1:
        raise ValueError(f"num_shards {n}: expected 1 or more")
    found = fmgpu.find_inputs(given)
    if not found["files"]:
        why = "; ".join(s["message"] for s in found["skipped"])
        raise fmgpu.BvhError(f"no .bvh files found in the inputs given{f' ({why})' if why else ''}")
    if parts_dir is None:
        head, name = os.path.split(os.path.abspath(out))
        parts_dir = os.path.join(head, f".{name}.ray-parts")
    parts_dir = os.fspath(parts_dir)
    os.makedirs(parts_dir, exist_ok=True)
    cwd = os.getcwd()
    status = None if status_dir is None else os.path.abspath(os.fspath(status_dir))
    options = dict(labels=os.fspath(labels) if isinstance(labels, os.PathLike) else labels,
                   label_regex=label_regex, hand=hand, backend=backend,
                   hand_map=None if hand_map is None else os.fspath(hand_map),
                   batch_mb=batch_mb)
    task = _remote(ray, _index_shard_task, max_retries, num_cpus)
    parts = [os.path.join(parts_dir, f"part{k}-of-{n}.fmlib") for k in range(1, n + 1)]
    refs = [task.remote(given, parts[k - 1], (k, n), options, cwd, status)
            for k in range(1, n + 1)]
    results = _get(ray, refs)

    order = {f: i for i, f in enumerate(found["files"])}
    up_front = results[0][0]["skipped"][: results[0][0]["skipped_up_front"]]
    skipped = []
    shards = []
    for (r, where) in results:
        own = r["skipped"][r["skipped_up_front"]:]
        skipped.extend(own)
        shards.append(dict(shard=r["shard"], files=r["files"], used=r["used"],
                           skipped=len(own), segments=r["segments"], written=r["written"],
                           **where))
    skipped.sort(key=lambda s: order.get(s["path"], -1))
    written = [p for p, (r, _) in zip(parts, results) if r["written"]]
    if not written:
        why = "; ".join(s["message"] for s in up_front + skipped)
        raise fmgpu.LibraryError(
            "no segments with finger motion in the inputs; nothing written"
            + (f" (skipped: {why})" if why else ""))
    m0 = time.perf_counter()
    merged = fmgpu.merge_libraries(written, out, tune=tune, backend=backend)
    merged["seconds"] = time.perf_counter() - m0
    if not keep_parts:
        shutil.rmtree(parts_dir, ignore_errors=True)
    seconds = time.perf_counter() - t0
    files = len(found["files"])
    return dict(output=out, files=files, used=sum(s["used"] for s in shards),
                skipped=up_front + skipped, shards=shards, merge=merged,
                segments=merged["segments"], seconds=seconds, files_per_s=files / seconds)


def synth_archive(
    paths: Union[PathLike, Sequence[PathLike]],
    library: PathLike,
    out_dir: PathLike,
    num_tasks: Optional[int] = None,
    *,
    transitions: str = "local",
    hand: str = "both",
    method: str = "frames",
    hand_map: Optional[PathLike] = None,
    backend: str = "cpu",
    max_retries: int = 3,
    num_cpus: float = 1,
    status_dir: Optional[PathLike] = None,
) -> Dict[str, Any]:
    """Synthesises every input found in ``paths`` into ``out_dir`` with the library, split
    into ``num_tasks`` Ray tasks (default: the cluster's CPUs) of consecutive inputs: the
    outputs ``fmgpu synth PATHS --library LIB -o out_dir`` writes, byte for byte, under the
    same names (mirroring the inputs below the folders given).

    An input that cannot be used is skipped with its reason and the others are written.
    Returns a dict: ``files`` (inputs), ``used``, ``reports`` (the entries ``fmgpu synth
    --report`` writes, in input order), ``skipped`` (path, reason, message, in input order,
    as ``--errors`` writes them), ``notes``, ``tasks`` (per task: ``files``, ``used``,
    ``host``, ``pid``, ``seconds``), ``seconds`` and ``files_per_s``.

    >>> r = fmgpu.ray.synth_archive("bodies/", "archive.fmlib", "out/", num_tasks=4)
    >>> r["used"], [(s["path"], s["reason"]) for s in r["skipped"]]
    """
    ray = _ray()
    t0 = time.perf_counter()
    plan = fmgpu.synth_plan(_paths(paths), os.fspath(out_dir))
    jobs = plan["jobs"]
    n = num_tasks if num_tasks is not None else _default_parts(ray)
    if n < 1:
        raise ValueError(f"num_tasks {n}: expected 1 or more")
    n = min(n, len(jobs))
    # Consecutive slices, so the tasks' reports put together are in input order.
    bounds = [len(jobs) * i // n for i in range(n + 1)]
    slices = [jobs[bounds[i]:bounds[i + 1]] for i in range(n)]
    cwd = os.getcwd()
    status = None if status_dir is None else os.path.abspath(os.fspath(status_dir))
    options = dict(transitions=transitions, hand=hand, method=method,
                   hand_map=None if hand_map is None else os.fspath(hand_map))
    task = _remote(ray, _synth_task, max_retries, num_cpus)
    refs = [task.remote(i, s, os.fspath(library), backend, options, cwd, status)
            for i, s in enumerate(slices)]
    results = _get(ray, refs)
    reports: List[Any] = []
    skipped = list(plan["skipped"])
    notes: List[str] = []
    tasks = []
    for s, (r, where) in zip(slices, results):
        reports.extend(r["reports"])
        skipped.extend(r["skipped"])
        notes.extend(r["notes"])
        tasks.append(dict(files=len(s), used=r["used"], **where))
    seconds = time.perf_counter() - t0
    return dict(files=len(jobs), used=len(reports), reports=reports, skipped=skipped,
                notes=notes, tasks=tasks, seconds=seconds, files_per_s=len(jobs) / seconds)
