"""fmgpu: finger motion for gesturing characters, estimated from wrist motion.

Bindings of the fmgpu Rust library: the same code the ``fmgpu`` command runs, on the GPU
(wgpu compute shaders) or the CPU.

Example::

    import fmgpu
    lib = fmgpu.Library.build("datasets_mini/gestures", labels="datasets_mini/labels.csv")
    lib.save("gestures.fmlib")
    for hand in lib.estimate("datasets_mini/freeform/freeform_01.bvh"):
        for s in hand["segments"]:
            print(hand["hand"], s["start"], s["end"], s["phase"], s["gesture"])
    out = lib.synth("body.bvh", transitions="local")
    print(out.rotations.shape)          # (frames, finger joints, 4), quaternions x, y, z, w
    out.write_bvh("body_fingers.bvh")   # the file `fmgpu synth` writes
    report = fmgpu.eval("datasets_mini/gestures", labels="datasets_mini/labels.csv", cv="file")

Archives: ``fmgpu.index_shard`` / ``fmgpu.merge_libraries`` (``fmgpu index --shard K/N`` and
``fmgpu merge``), ``Library.synth_files`` (``fmgpu synth`` over many inputs), and
``fmgpu.ray`` to run them as Ray tasks (``import fmgpu.ray``; Ray itself is optional).
"""

from ._fmgpu import (
    BackendError,
    Bvh,
    BvhError,
    EstimateError,
    FmgpuError,
    HandError,
    LabelError,
    Library,
    LibraryError,
    Synthesis,
    __version__,
    eval,
    find_inputs,
    index_shard,
    merge_libraries,
    read_bvh,
    synth_plan,
)

__all__ = [
    "BackendError",
    "Bvh",
    "BvhError",
    "EstimateError",
    "FmgpuError",
    "HandError",
    "LabelError",
    "Library",
    "LibraryError",
    "Synthesis",
    "__version__",
    "eval",
    "find_inputs",
    "index_shard",
    "merge_libraries",
    "read_bvh",
    "synth_plan",
]
