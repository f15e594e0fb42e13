"""Type stubs of fmgpu (the native module fmgpu._fmgpu, re-exported)."""

import os
import pathlib
from typing import Any, Dict, List, Literal, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

PathLike = Union[str, "os.PathLike[str]"]
Paths = Union[PathLike, Sequence[PathLike]]
Labels = Union[PathLike, Mapping[str, str], None]
Hand = Literal["left", "right", "both"]
BackendName = Literal["auto", "gpu", "cpu"]
MethodName = Literal["frames", "mousas", "flat", "joerg2012"]

__version__: str

class FmgpuError(Exception):
    """Base class of every fmgpu error; the message is the Rust error's, naming file and line."""

class BvhError(FmgpuError):
    """A BVH file cannot be read or written."""

class LibraryError(FmgpuError):
    """A library cannot be built, read or written."""

class LabelError(FmgpuError):
    """A labels CSV or regular expression cannot be used."""

class HandError(FmgpuError):
    """The hands of a skeleton cannot be found."""

class EstimateError(FmgpuError):
    """Estimation, synthesis or evaluation failed."""

class BackendError(FmgpuError):
    """The compute backend cannot be opened or failed."""

class Bvh:
    """A BVH capture.

    >>> bvh = fmgpu.read_bvh("datasets_mini/freeform/debate_01.bvh")
    >>> bvh.channels.shape        # (frames, channels)
    (1204, 156)
    """

    path: Optional[pathlib.Path]
    @property
    def frames(self) -> int: ...
    @property
    def fps(self) -> float: ...
    @property
    def frame_time(self) -> float: ...
    @property
    def joint_names(self) -> List[str]: ...
    @property
    def parents(self) -> List[Optional[int]]: ...
    @property
    def channel_names(self) -> List[str]:
        """One per column of `channels`: "Joint.Xrotation"."""
    @property
    def channels(self) -> npt.NDArray[np.float32]:
        """frames × channels, positions in file units and rotations in degrees."""
    def write_bvh(self, path: PathLike) -> None:
        """Writes the capture as BVH (atomically)."""

class Synthesis:
    """An input given finger motion by `Library.synth`.

    >>> out = lib.synth("body.bvh")
    >>> out.rotations.shape       # (frames, finger joints of both hands, 4): x, y, z, w
    >>> out.write_bvh("body_fingers.bvh")
    """

    hands: List[str]
    fingers_added: List[str]
    joint_names: List[str]
    joint_hands: List[str]
    frames: int
    @property
    def rotations(self) -> npt.NDArray[np.float32]:
        """frames × joints × 4 unit quaternions (x, y, z, w): the finger joints' local
        rotations as written, joints in `joint_names` order."""
    @property
    def confidence(self) -> Dict[str, npt.NDArray[np.float32]]:
        """The per-frame method's confidence per hand ("left", "right"): one value per frame
        in [0, 1], below 1 where the frame is drawn toward the library's median pose; empty
        for the segment methods."""
    @property
    def bvh(self) -> Bvh: ...
    def write_bvh(self, path: PathLike) -> None:
        """Writes the output BVH: the same file `fmgpu synth` writes."""

class Library:
    """A motion library (.fmlib), with the backend it computes on.

    >>> lib = fmgpu.Library.build("datasets_mini/gestures", labels="datasets_mini/labels.csv")
    >>> lib.save("gestures.fmlib")
    >>> lib = fmgpu.Library.load("gestures.fmlib", backend="cpu")
    """

    path: Optional[pathlib.Path]
    @staticmethod
    def build(
        paths: Paths,
        labels: Labels = None,
        *,
        label_regex: Optional[str] = None,
        hand: Hand = "both",
        backend: BackendName = "auto",
        hand_map: Optional[PathLike] = None,
        tune: bool = True,
        out: Optional[PathLike] = None,
    ) -> "Library":
        """Builds a library as `fmgpu index` does (into `out`, or a temporary file)."""
    @staticmethod
    def load(path: PathLike, *, backend: BackendName = "auto") -> "Library": ...
    def save(self, path: PathLike) -> None: ...
    @property
    def backend(self) -> str: ...
    @property
    def labels(self) -> List[str]: ...
    @property
    def sources(self) -> List[str]: ...
    @property
    def segments(self) -> List[Dict[str, Any]]:
        """hand, source, start, end, fps, phase, label of every segment."""
    def __len__(self) -> int: ...
    def estimate(
        self,
        bvh: Union[Bvh, PathLike],
        *,
        hand: Hand = "both",
        method: MethodName = "frames",
        hand_map: Optional[PathLike] = None,
    ) -> List[Dict[str, Any]]:
        """What `fmgpu estimate --json` prints: per hand {hand, method, scorer, frames,
        segments: [{start, end, phase, phase_margin, gesture, gesture_margin, runner_up,
        library_source, library_frames, library_label, library_phase, dtw_distance}]}."""
    def synth(
        self,
        bvh: Union[Bvh, PathLike],
        *,
        transitions: Literal["local", "global", "none"] = "local",
        hand: Hand = "both",
        method: MethodName = "frames",
        hand_map: Optional[PathLike] = None,
    ) -> Synthesis: ...
    def synth_files(
        self,
        paths: Paths,
        out: PathLike,
        *,
        transitions: Literal["local", "global", "none"] = "local",
        hand: Hand = "both",
        method: MethodName = "frames",
        hand_map: Optional[PathLike] = None,
    ) -> Dict[str, Any]:
        """`fmgpu synth PATHS --library LIB -o out`, skip-and-report: {jobs, used, reports
        (the `--report` entries, input order), skipped ([{path, reason, message}], what
        `--errors` writes), notes}.

        >>> r = lib.synth_files("takes/", "out/")
        >>> r["used"], [s["reason"] for s in r["skipped"]]
        """
    def synth_jobs(
        self,
        jobs: Sequence[Tuple[PathLike, PathLike]],
        *,
        transitions: Literal["local", "global", "none"] = "local",
        hand: Hand = "both",
        method: MethodName = "frames",
        hand_map: Optional[PathLike] = None,
    ) -> Dict[str, Any]:
        """`synth_files` over given (input, output) pairs, e.g. a slice of
        `synth_plan(...)["jobs"]`; the same dict.

        >>> lib.synth_jobs(fmgpu.synth_plan("takes/", "out/")["jobs"][:8])["used"]
        """

def find_inputs(paths: Paths) -> Dict[str, Any]:
    """The inputs a batch command takes: {files (path order, each once), skipped}.

    >>> fmgpu.find_inputs("archive/")["files"][:2]
    """

def synth_plan(paths: Paths, out: PathLike) -> Dict[str, Any]:
    """Where `fmgpu synth PATHS -o out` writes each input: {jobs: [(input, output)],
    skipped}.

    >>> fmgpu.synth_plan("takes/", "out/")["jobs"][0]
    ('takes/a.bvh', 'out/a.bvh')
    """

def index_shard(
    paths: Paths,
    out: PathLike,
    *,
    shard: Optional[Tuple[int, int]] = None,
    labels: Labels = None,
    label_regex: Optional[str] = None,
    hand: Hand = "both",
    backend: BackendName = "auto",
    hand_map: Optional[PathLike] = None,
    tune: bool = True,
    resume: bool = False,
    batch_mb: int = 32,
) -> Dict[str, Any]:
    """`fmgpu index PATHS -o out [--shard K/N]` with its skip-and-report behaviour:
    {output, written, shard, inputs, files, used, skipped ([{path, reason, message}]),
    skipped_up_front, segments, active, labels, resumed}. Shards are not tuned.

    >>> r = fmgpu.index_shard("archive/", "part1.fmlib", shard=(1, 4), labels="archive/labels.csv")
    >>> r["used"], [s["reason"] for s in r["skipped"]]
    """

def merge_libraries(
    parts: Sequence[PathLike],
    out: PathLike,
    *,
    tune: bool = True,
    backend: BackendName = "auto",
) -> Dict[str, Any]:
    """`fmgpu merge PARTS -o out` (tuned unless tune=False): {output, sources, segments,
    tuned}.

    >>> fmgpu.merge_libraries(["part1.fmlib", "part2.fmlib"], "archive.fmlib", backend="cpu")
    """

def read_bvh(path: PathLike, *, accept_frame_count: bool = False, fps: Optional[float] = None) -> Bvh:
    """Reads a BVH file (the CLI's reader)."""

def eval(
    paths: Paths,
    labels: Labels = None,
    *,
    label_regex: Optional[str] = None,
    cv: Literal["segment", "file", "label", "block"] = "file",
    hand: Hand = "both",
    backend: BackendName = "auto",
    oracle: bool = True,
    only: Optional[Sequence[str]] = None,
    details: bool = False,
    hand_map: Optional[PathLike] = None,
) -> Dict[str, Any]:
    """Cross-validation: the report `fmgpu eval --json` prints."""
