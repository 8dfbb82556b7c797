"""The Zarr store of a workspace run: one store per run, one array per field, chunked
along the sample axis; a chunk is written whole, then marked in `done`."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

FORMAT_VERSION = 2
ATTRS = "ctr_jax"  # the run's record: settings, robot description, versions
SUMMARY_ATTR = "summary"
DONE = "done"

# name: (trailing shape, dtype, fill value, trailing dimension names). `index` holds the
# sample numbers: written with its chunk, so a finished chunk names its own samples.
_ARRAYS: dict[str, tuple[tuple[int, ...], str, Any, tuple[str, ...]]] = {
    "index": ((), "int64", -1, ()),
    "actuation": ((-1,), "float64", np.nan, ("actuator",)),
    "tip_position": ((3,), "float64", np.nan, ("axis",)),
    "tip_rotation": ((3, 3), "float64", np.nan, ("row", "column")),
    "converged": ((), "bool", False, ()),
    "residual_norm": ((), "float64", np.nan, ()),
    "iterations": ((), "int64", -1, ()),
    "result": ((), "int32", -1, ()),
    "last_iterate_tip_position": ((3,), "float64", np.nan, ("axis",)),
}
FIELDS = tuple(_ARRAYS)


def _zarr():
    import zarr

    return zarr


def is_store(path: Path) -> bool:
    """`path` holds a Zarr store (its root `zarr.json`)."""
    return (Path(path) / "zarr.json").is_file()


def plot_path(out: Path) -> Path:
    """Where the plot of the run in `out` goes: beside the store (a file inside it
    would not be part of the Zarr hierarchy), `run.zarr` → `run.png`."""
    out = Path(out)
    return out.with_name((out.stem if out.suffix == ".zarr" else out.name) + ".png")


def create(out: Path, record: dict, num: int, chunk: int, num_actuators: int,
           actuator_labels=None) -> None:
    """A new, empty store: every array at its full size, nothing written yet."""
    zarr = _zarr()
    root = zarr.open_group(str(out), mode="w-")
    for name, (tail, dtype, fill, dims) in _ARRAYS.items():
        tail = tuple(num_actuators if t == -1 else t for t in tail)
        arr = root.create_array(name, shape=(num, *tail), chunks=(chunk, *tail),
                                dtype=dtype, fill_value=fill,
                                dimension_names=("sample", *dims))
        if name == "actuation" and actuator_labels is not None:
            arr.attrs["actuators"] = [f"{n} ({u})" for n, u in actuator_labels]
    # One chunk per flag: writers of different chunks never touch the same file. Not
    # compressed, so a torn write (an empty file) fails to decode and reads as not done.
    root.create_array(DONE, shape=(math.ceil(num / chunk),), chunks=(1,), dtype="bool",
                      fill_value=False, dimension_names=("chunk",), compressors=None)
    root.attrs[ATTRS] = record


def read_record(out: Path) -> dict:
    zarr = _zarr()
    root = zarr.open_group(str(out), mode="r")
    record = root.attrs.get(ATTRS)
    if not isinstance(record, dict):
        raise ValueError(f"{out}: a Zarr store, but not a workspace run (no {ATTRS!r} "
                         "attribute)")
    return record


def write_chunk(out: str, k: int, start: int, data: dict[str, np.ndarray]) -> None:
    """Write chunk `k` (samples `start` … `start + len`) whole, then mark it done: a
    process killed before the mark leaves a chunk that is redone, never trusted."""
    zarr = _zarr()
    root = zarr.open_group(str(out), mode="r+")
    stop = start + data["index"].shape[0]
    for name in FIELDS:
        root[name][start:stop] = data[name]
    root[DONE][k] = True


def write_summary(out: Path, summary: dict) -> None:
    zarr = _zarr()
    root = zarr.open_group(str(out), mode="r+")
    root.attrs[SUMMARY_ATTR] = summary


def read_summary(out: Path) -> dict | None:
    zarr = _zarr()
    return zarr.open_group(str(out), mode="r").attrs.get(SUMMARY_ATTR)


def new_record(settings: dict, base, robot_file, version: str) -> dict:
    import jax

    return {
        "format_version": FORMAT_VERSION,
        "ctr_jax_version": version,
        "jax_version": jax.__version__,
        "zarr_version": _zarr().__version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "settings": settings,
        "fields": list(FIELDS),
        "base_position": np.asarray(base).tolist(),
        "robot_file": None if robot_file is None else str(robot_file),
    }


def finished_chunks(out: Path, num: int, chunk: int) -> np.ndarray:
    """The chunks marked done whose samples are the ones they should hold (bool per
    chunk). A flag or index that cannot be read counts as not done."""
    zarr = _zarr()
    root = zarr.open_group(str(out), mode="r")
    num_chunks = math.ceil(num / chunk)
    done = _read_per_chunk(root[DONE], num_chunks, 1, lambda k: np.zeros(1, bool))
    index = _read_per_chunk(root["index"], num_chunks, chunk,
                            lambda k: np.full(min(chunk, num - k * chunk), -1, np.int64))
    ok = np.zeros(num_chunks, bool)
    for k in np.flatnonzero(done):
        start, stop = k * chunk, min((k + 1) * chunk, num)
        ok[k] = np.array_equal(index[start:stop], np.arange(start, stop))
    return ok


def _read_per_chunk(arr, num_chunks: int, chunk: int, fallback) -> np.ndarray:
    """`arr[:]`, or where that fails (a damaged chunk), chunk by chunk with `fallback(k)`
    for the chunks that cannot be read."""
    try:
        return arr[:]
    except Exception:
        parts = []
        for k in range(num_chunks):
            try:
                parts.append(arr[k * chunk:(k + 1) * chunk])
            except Exception:
                parts.append(fallback(k))
        return np.concatenate(parts)


def read_chunks(out: Path, ks, num: int, chunk: int) -> dict[str, np.ndarray]:
    """The fields of chunks `ks` (finished ones), concatenated in sample order."""
    zarr = _zarr()
    root = zarr.open_group(str(out), mode="r")
    ks = sorted(int(k) for k in ks)
    if len(ks) == math.ceil(num / chunk):  # a complete run: whole arrays, one read each
        return {name: root[name][:] for name in FIELDS}
    data = {name: [] for name in FIELDS}
    for k in ks:
        start, stop = k * chunk, min((k + 1) * chunk, num)
        for name in FIELDS:
            data[name].append(root[name][start:stop])
    return {name: np.concatenate(parts) if parts else root[name][0:0]
            for name, parts in data.items()}
