"""The storage of a workspace run: the result, the settings, preparing the Zarr store,
`load_workspace` (of a store, or of a folder of `.npz` chunks written by earlier
versions)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import warnings
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._load import Load
from .._paths import cannot_write
from . import _store

# The `.npz` layout of earlier versions (read, not written).
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
SUMMARY = "summary.json"
PLOT = "workspace.png"
CHUNKS = "chunks"
_BATCH = "batch"
_FIELDS = (
    "index",
    "actuation",
    "tip_position",
    "tip_rotation",
    "converged",
    "residual_norm",
    "iterations",
    "last_iterate_tip_position",
)
_UNKNOWN_RESULT = -1  # the `result` of a failed sample in a run that did not record it


# --- results ---------------------------------------------------------------------------


class WorkspaceResult(eqx.Module):
    """The samples of a workspace run, as NumPy arrays in sample order.

    **Fields:**

    - `index`: sample numbers 0 … N−1, shape (N,).
    - `actuation`: the (admissible) actuations, shape (N, n_q).
    - `tip_position` (N, 3) and `tip_rotation` (N, 3, 3): the tip pose in the base
      frame; NaN where the solve did not converge.
    - `converged` (N,), `residual_norm` (N,, scaled, dimensionless), `iterations` (N,).
    - `last_iterate_tip_position` (N, 3): the tip of the last Newton iterate (equal to
      `tip_position` where converged; where not, only a place to mark the failure).
    - `result` (N,): how each sample ended, the integer values of [`ctr_jax.Result`][]
      (0 converged; −1 for a failure in a run of the `.npz` layout, which did not
      record why).
    - `base_position` (3,): the robot's base (the pose at $s = 0$).
    - `out`: the output folder, or `None`.
    - `expected_samples`: the run's sample count N (`None`: not known). A result read
      from a partial or damaged run holds fewer: see `complete` and `missing_ranges`.
    """

    index: np.ndarray
    actuation: np.ndarray
    tip_position: np.ndarray
    tip_rotation: np.ndarray
    converged: np.ndarray
    residual_norm: np.ndarray
    iterations: np.ndarray
    last_iterate_tip_position: np.ndarray
    result: np.ndarray
    base_position: np.ndarray
    out: Path | None = None
    expected_samples: int | None = None

    @property
    def num_samples(self) -> int:
        return int(self.index.shape[0])

    @property
    def complete(self) -> bool:
        """Every sample of the run is here (True when the run's size is not known)."""
        return self.expected_samples is None or self.num_samples == self.expected_samples

    def missing_ranges(self) -> list[tuple[int, int]]:
        """The sample numbers absent from this result, as `(start, stop)` ranges."""
        if self.expected_samples is None:
            return []
        present = np.zeros(self.expected_samples, bool)
        present[self.index] = True
        ranges, start = [], None
        for i, ok in enumerate(present.tolist() + [True]):
            if not ok and start is None:
                start = i
            elif ok and start is not None:
                ranges.append((start, i))
                start = None
        return ranges

    @property
    def failure_rate(self) -> float:
        n = self.num_samples
        return float(np.sum(~self.converged)) / n if n else 0.0

    def summary(self) -> dict[str, Any]:
        """Counts, failure rate, bounding box and reach (largest distance of a
        converged tip from the base), JSON-ready."""
        ok = self.converged
        tips = self.tip_position[ok]
        n_ok = int(np.sum(ok))
        out: dict[str, Any] = {
            "samples": self.num_samples,
            "converged": n_ok,
            "failed": self.num_samples - n_ok,
            "failure_rate": self.failure_rate,
            "base_position": self.base_position.tolist(),
        }
        if n_ok:
            out["bounding_box"] = {
                "min": tips.min(axis=0).tolist(),
                "max": tips.max(axis=0).tolist(),
            }
            out["reach"] = float(np.max(np.linalg.norm(tips - self.base_position, axis=1)))
            out["max_residual_norm_converged"] = float(np.max(self.residual_norm[ok]))
        else:
            out["bounding_box"] = None
            out["reach"] = None
        return out


def _concatenate(parts: list[dict[str, np.ndarray]], base, num_actuators, out,
                 expected=None):
    if parts:
        data = {k: np.concatenate([p[k] for p in parts]) for k in _store.FIELDS}
    else:
        data = {
            "index": np.zeros(0, np.int64),
            "actuation": np.zeros((0, num_actuators)),
            "tip_position": np.zeros((0, 3)),
            "tip_rotation": np.zeros((0, 3, 3)),
            "converged": np.zeros(0, bool),
            "residual_norm": np.zeros(0),
            "iterations": np.zeros(0, np.int64),
            "last_iterate_tip_position": np.zeros((0, 3)),
            "result": np.zeros(0, np.int32),
        }
    return WorkspaceResult(**data, base_position=np.asarray(base), out=out,
                           expected_samples=expected)


# --- settings -----------------------------------------------------------------------------


_RESULT_FIELDS = _store.FIELDS[2:]  # what a solve fills in


def _fingerprint(model) -> str:
    """A hash of the model's structure and parameter values."""
    arrays, static = eqx.partition(model, eqx.is_array)
    h = hashlib.sha256(repr(jax.tree.structure(arrays)).encode())
    h.update(repr(static).encode())
    for leaf in jax.tree.leaves(arrays):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(str((a.dtype, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _load_json(load: Load) -> dict[str, Any]:
    return {
        f.name: np.asarray(getattr(load, f.name)).tolist() for f in dataclasses.fields(load)
    }


def _settings(model, samples, num_samples, scheme, seed, bounds, user_bounds, chunk_size,
              load, integrator, newton):
    settings = {
        "robot": {
            "type": type(model).__name__,
            "describe": model.describe(),
            "fingerprint": _fingerprint(model),
            "num_actuators": model.num_actuators,
        },
        "scheme": scheme,
        "seed": int(seed),
        "bounds": {
            "lower": bounds[0].tolist(),
            "upper": bounds[1].tolist(),
            "given": bool(user_bounds),
        },
        "samples_requested": int(samples),
        "samples": int(num_samples),
        "chunk_size": int(chunk_size),
        "load": _load_json(load),
        "integrator": repr(integrator),
        "newton": repr(newton),
        "dtype": str(jnp.dtype(jnp.result_type(float))),
    }
    return json.loads(json.dumps(settings))  # the form it takes after a round trip


def _version() -> str:
    from .. import __version__

    return __version__


# --- the output store ----------------------------------------------------------------------


def _prepare_store(out: Path, settings: dict, resume: bool, base, robot_file,
                   num_actuators: int, actuator_labels=None) -> np.ndarray:
    """Create the store of a new run, or check the stored settings of a resumed one;
    returns which chunks are already finished (bool per chunk)."""
    num, chunk = settings["samples"], settings["chunk_size"]
    if (out / MANIFEST).exists():
        raise ValueError(
            f"out = {str(out)!r} holds a run in the .npz layout of earlier versions "
            f"({MANIFEST}); read it with load_workspace, or convert it to a Zarr store "
            "with workspace.convert_workspace and resume that"
        )
    if _store.is_store(out):
        if not resume:
            raise ValueError(
                f"out = {str(out)!r} already holds a workspace run (a Zarr store); pass "
                "resume=True (--resume) to finish it, or choose another folder"
            )
        try:
            old = _store.read_record(out)
        except ValueError:
            raise
        except Exception as e:
            raise ValueError(f"{out}: cannot read the store's attributes ({e})") from None
        _check_manifest(out, old, settings)
        return _store.finished_chunks(out, num, chunk)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(
            f"out = {str(out)!r}: cannot create the output folder ({e.strerror or e})"
        ) from None
    reason = cannot_write(out)  # before any solving, not at the first chunk
    if reason:
        raise ValueError(f"out = {str(out)!r}: the folder {out} {reason}")
    if any(out.iterdir()):
        raise ValueError(f"out = {str(out)!r}: the folder is not empty and holds no "
                         "workspace run; choose another folder")
    record = _store.new_record(settings, base, robot_file, _version())
    try:
        _store.create(out, record, num, chunk, num_actuators, actuator_labels)
    except OSError as e:
        raise ValueError(
            f"out = {str(out)!r}: the output folder is not writable ({e.strerror or e})"
        ) from None
    return np.zeros(math.ceil(num / chunk), bool)


def _check_manifest(path: Path, old: dict, settings: dict) -> None:
    if old.get("format_version") != _store.FORMAT_VERSION:
        raise ValueError(
            f"{path}: format_version {old.get('format_version')!r}, this version "
            f"writes {_store.FORMAT_VERSION}; start a new folder"
        )
    diff = _differences(old.get("settings", {}), settings)
    if diff:
        shown = "; ".join(f"{key}: stored {_short(a)}, now {_short(b)}"
                          for key, a, b in diff[:4])
        more = f"; and {len(diff) - 4} more" if len(diff) > 4 else ""
        raise _SettingsMismatch(path, f"({shown}{more})")


class _SettingsMismatch(ValueError):
    """A resume whose settings differ from the stored run's; `details` lists them."""

    def __init__(self, path, details: str):
        super().__init__(
            f"{path}: cannot resume: the run was started with other settings {details}")
        self.details = details


# Recorded in the manifest, but not a difference: bounds given equal to the robot's own
# are the same run.
_NOT_COMPARED = frozenset({"bounds.given"})


def _differences(stored, now, prefix="") -> list[tuple[str, Any, Any]]:
    """The leaves in which two settings trees differ, as (dotted path, stored, now)."""
    if isinstance(stored, dict) and isinstance(now, dict):
        out = []
        for key in sorted(set(stored) | set(now)):
            path = f"{prefix}{key}"
            if path in _NOT_COMPARED:
                continue
            out += _differences(stored.get(key), now.get(key), path + ".")
        return out
    if isinstance(stored, list) and isinstance(now, list) and len(stored) == len(now):
        out = []
        for i, (a, b) in enumerate(zip(stored, now)):
            out += _differences(a, b, f"{prefix[:-1]}[{i}].")
        return out
    return [] if stored == now else [(prefix[:-1], stored, now)]


def _short(value) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= 60 else text[:57] + "..."


def load_workspace(out) -> WorkspaceResult:
    """Read the samples of a (finished or partial) workspace run.

    **Arguments:**

    - `out`: the Zarr store of [`sample`][] or `ctr-jax workspace`, or the output
      folder of a run in the `.npz` layout of earlier versions.

    **Returns:** a [`WorkspaceResult`][] with the samples of every finished chunk. When
    some are missing (an interrupted run) or damaged (unreadable, or not the samples
    the chunk should hold), it says so: a `UserWarning` naming the chunks, and the
    result's `complete` is False and `missing_ranges()` lists the absent samples
    (`ctr-jax workspace ... --resume` solves them again).
    """
    out = Path(out)
    if _store.is_store(out):
        return _load_store(out)
    if (out / MANIFEST).exists():
        return _load_npz(out)
    raise ValueError(f"{out}: neither a Zarr store nor a folder with {MANIFEST}; not a "
                     "workspace run")


def _load_store(out: Path) -> WorkspaceResult:
    record = _store.read_record(out)
    settings = record["settings"]
    chunk, num = settings["chunk_size"], settings["samples"]
    finished = _store.finished_chunks(out, num, chunk)
    data = _store.read_chunks(out, np.flatnonzero(finished), num, chunk)
    summary = _store.read_summary(out) or {}
    base = summary.get("base_position", record.get("base_position", [0.0, 0.0, 0.0]))
    result = WorkspaceResult(**data, base_position=np.asarray(base), out=out,
                             expected_samples=num)
    absent = np.flatnonzero(~finished).tolist()
    if absent:
        _warn_missing(out, num, result.num_samples, absent, [])
    return result


def _load_npz(out: Path) -> WorkspaceResult:
    try:
        manifest = json.loads((out / MANIFEST).read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{out / MANIFEST}: cannot read the manifest ({e})") from None
    settings = manifest["settings"]
    chunk, num = settings["chunk_size"], settings["samples"]
    parts, absent, damaged = [], [], []
    for k in range(math.ceil(num / chunk)):
        expected = np.arange(k * chunk, min((k + 1) * chunk, num))
        data = _read_chunk(out, k, expected)
        if data is not None:
            parts.append(data)
        else:
            (damaged if _chunk_path(out, k).exists() else absent).append(k)
    base = manifest.get("base_position", [0.0, 0.0, 0.0])
    summary_path = out / SUMMARY
    if summary_path.exists():
        base = json.loads(summary_path.read_text()).get("base_position", base)
    result = _concatenate(parts, base, settings["robot"]["num_actuators"], out, num)
    if absent or damaged:
        _warn_missing(out, num, result.num_samples, absent, damaged)
    return result


def _warn_missing(out, num, present, absent, damaged):
    what = [f"{len(ks)} {kind} ({_chunk_list(ks)})"
            for kind, ks in (("missing", absent), ("damaged", damaged)) if ks]
    warnings.warn(
        f"{out}: {num - present:,} of {num:,} samples are not in the result; chunks "
        f"{' and '.join(what)}; run the same workspace command with --resume to solve "
        "them", UserWarning, stacklevel=3)


# --- the .npz layout of earlier versions ----------------------------------------------------


def _chunk_path(out: Path, k: int) -> Path:
    return out / CHUNKS / f"chunk-{k:06d}.npz"


def _read_chunk(out: Path, k: int, expected: np.ndarray) -> dict[str, np.ndarray] | None:
    """A finished chunk, or None if it is missing or not the expected samples."""
    path = _chunk_path(out, k)
    if not path.exists():
        return None
    try:
        with np.load(path) as f:
            data = {name: f[name] for name in _FIELDS}
    except Exception:  # a damaged file is redone, not trusted
        return None
    if not np.array_equal(data["index"], expected):
        return None
    data["result"] = np.where(data["converged"], 0, _UNKNOWN_RESULT).astype(np.int32)
    return data


def _chunk_list(ks: list[int], shown: int = 6) -> str:
    text = ", ".join(str(k) for k in ks[:shown])
    return text + (f", … ({len(ks) - shown} more)" if len(ks) > shown else "")


def convert_workspace(folder, out) -> Path:
    """Copy a run in the `.npz` layout of earlier versions (finished or partial) into a
    new Zarr store; `sample(..., out=out, resume=True)` with the run's settings then
    solves only the chunks it lacked.

    **Arguments:**

    - `folder`: the old run's folder (`manifest.json`, `chunks/`).
    - `out`: the new store (must not exist, or be an empty folder).

    **Returns:** the store's path. The `result` of a failed sample, not recorded by the
    old layout, is −1.
    """
    folder, out = Path(folder), Path(out)
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{folder}: not a run in the .npz layout ({e})") from None
    if manifest.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{folder / MANIFEST}: format_version "
                         f"{manifest.get('format_version')!r}, expected {FORMAT_VERSION}")
    if _store.is_store(out) or (out.exists() and any(out.iterdir())):
        raise ValueError(f"out = {str(out)!r} exists and is not empty")
    settings = manifest["settings"]
    chunk, num = settings["chunk_size"], settings["samples"]
    record = _store.new_record(settings, manifest.get("base_position", [0.0, 0.0, 0.0]),
                               manifest.get("robot_file"), _version())
    record["converted_from"] = {"folder": str(folder),
                                "ctr_jax_version": manifest.get("ctr_jax_version")}
    out.mkdir(parents=True, exist_ok=True)
    _store.create(out, record, num, chunk, settings["robot"]["num_actuators"])
    for k in range(math.ceil(num / chunk)):
        start = k * chunk
        data = _read_chunk(folder, k, np.arange(start, min(start + chunk, num)))
        if data is not None:
            _store.write_chunk(str(out), k, start, data)
    return out
