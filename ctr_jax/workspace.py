"""Workspace sampling: solve a robot at many admissible actuations and record where its
tip goes.

```python
import jax
jax.config.update("jax_enable_x64", True)
from ctr_jax import workspace
from ctr_jax import load_robot

robot = load_robot("robots/table5_1.toml")
result = workspace.sample(robot, 10_000, scheme="sobol", out="ws")   # or out=None
result.tip_position[result.converged]                              # (k, 3) array
```

**How samples are drawn.** A scheme (`"random"`, `"sobol"`, `"halton"`, `"grid"`)
gives points of the unit cube $[0, 1]^{n_q}$; with the default bounds the model's own
`actuation_from_unit` maps them onto admissible actuations (for concentric tubes, onto
the ordered-β set, which is not a box). User `bounds` must lie inside the model's
`actuation_bounds()`; the cube is then mapped affinely onto them and points the model
does not admit (`is_admissible`) are skipped, the stream continuing until the requested
count is reached (a grid keeps only its admissible points). Every sample is admissible.

**How they are solved.** In chunks of `chunk_size` samples by
[`ctr_jax.solve_batch`][]: Newton in short passes over the chunk, converged samples
leaving between passes and the rest packed into smaller buckets (a few compiled
shapes), then a warm start from the nearest converged neighbour and continuation for
what is left. Each bucket is split over all JAX devices along the batch axis
(`jax.shard_map` over a 1-D mesh; buckets are multiples of the device count).
Samples that still do not converge are kept with `converged = False`, NaN tip pose and
their residual; they are never dropped.

**Several devices.**

- CPU cores: `XLA_FLAGS=--xla_force_host_platform_device_count=2` (set before JAX is
  imported) makes two CPU devices; `sample` uses all of them (or pass `devices=`).
- A GPU: nothing to do; JAX's default devices are used.
- Several hosts: not spread yet. Under `jax.distributed.initialize(...)` every
  process draws the same samples (same seed), solves every chunk on its own local
  devices, and only process 0 writes the output folder: correct, but no faster than
  one host.

**Output folder** (`out=`; every file opens without ctr-jax):

- `manifest.json`, written first: robot, scheme, seed, bounds, sample count, chunk
  size, load, solver settings, versions.
- `chunks/chunk-NNNNNN.npz`, one NumPy archive per chunk, written atomically (a
  temporary name, then `os.replace`): `index`, `actuation`, `tip_position`,
  `tip_rotation`, `converged`, `residual_norm`, `iterations` and
  `last_iterate_tip_position` (the tip of the last Newton iterate: equal to the tip when
  converged, a location to mark failures at otherwise; not a solution).
- `summary.json` (counts, failure rate, bounding box, reach, throughput) and
  `workspace.png` (3D scatter and three projections of the reachable tip positions,
  failures marked), written at the end.

A run killed at any moment is finished by the same call with `resume=True`
(`ctr-jax workspace … --resume`): finished chunks are kept, leftover temporary files
are removed, the manifest must match, and no sample is solved or stored twice.
One process per output folder at a time.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._core.batch import _mesh, solve_batch
from ._core.integrate import AbstractIntegrator, resolve_integrator
from ._core.problem import AbstractRobotModel
from ._core.shooting import Newton
from ._core.solve import DEFAULT_INTEGRATOR, DEFAULT_NEWTON
from ._load import Load
from ._paths import cannot_write
from ._workspace_cli import add_workspace_parser, cmd_workspace
from ._workspace_sequences import SCHEMES, UnitSequence, grid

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


# --- results ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class WorkspaceResult:
    """The samples of a workspace run, as NumPy arrays in sample order.

    **Fields:**

    - `index`: sample numbers 0 … N−1, shape (N,).
    - `actuation`: the (admissible) actuations, shape (N, n_q).
    - `tip_position` (N, 3) and `tip_rotation` (N, 3, 3): the tip pose in the base
      frame; NaN where the solve did not converge.
    - `converged` (N,), `residual_norm` (N,, scaled, dimensionless), `iterations` (N,).
    - `last_iterate_tip_position` (N, 3): the tip of the last Newton iterate (equal to
      `tip_position` where converged; where not, only a place to mark the failure).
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
        data = {k: np.concatenate([p[k] for p in parts]) for k in _FIELDS}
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
        }
    return WorkspaceResult(**data, base_position=np.asarray(base), out=out,
                           expected_samples=expected)


# --- drawing the samples -----------------------------------------------------------------


def resolve_bounds(model: AbstractRobotModel, bounds=None):
    """The sampling box: the model's `actuation_bounds()` or user `bounds` checked
    against them.

    **Arguments:**

    - `model`: the robot.
    - `bounds`: `None`, or `(lower, upper)`, each of shape (n_q,), in the model's
      actuation order and SI units; a NaN (or `None`) entry keeps the model's bound.

    **Returns:** `(lower, upper, user_given)` as NumPy arrays and a bool.

    Raises `ValueError` naming the actuator and value when a bound lies outside the
    model's constraints, when lower > upper, or when the shapes are wrong.
    """
    n = model.num_actuators
    try:
        lo_m, hi_m = (np.asarray(b, dtype=float).reshape(n) for b in model.actuation_bounds())
    except NotImplementedError:
        # No box of its own (tendon tensions have no upper limit): the user's bounds,
        # every one given, and the model's `is_admissible` filter what is sampled.
        if bounds is None:
            labels = ", ".join(f"{name} ({unit})" for name, unit in model.actuator_labels())
            raise ValueError(
                f"a {type(model).__name__} declares no actuation bounds: give bounds for "
                f"each of its {n} actuators ({labels}; on the command line --bounds LO HI "
                f"once per actuator, e.g. --bounds 0 5 for a tension in N)"
            ) from None
        lo_m, hi_m = np.full(n, -np.inf), np.full(n, np.inf)
    if bounds is None:
        return lo_m, hi_m, False
    try:
        lo, hi = bounds
    except (TypeError, ValueError):
        raise ValueError(f"bounds must be a pair (lower, upper), got {bounds!r}") from None

    def as_array(x, name):
        x = np.asarray([np.nan if v is None else v for v in np.atleast_1d(x)], dtype=float)
        if x.shape != (n,):
            raise ValueError(
                f"bounds: {name} must have {n} entries (one per actuator of the "
                f"{type(model).__name__}), got {x.shape[0]}"
            )
        return x

    lo, hi = as_array(lo, "lower"), as_array(hi, "upper")
    lo = np.where(np.isnan(lo), lo_m, lo)
    hi = np.where(np.isnan(hi), hi_m, hi)
    unbounded = np.flatnonzero(~(np.isfinite(lo) & np.isfinite(hi)))
    if unbounded.size:
        raise ValueError(
            f"bounds: actuator {int(unbounded[0])} has no finite bound of its own; give "
            f"both its lower and upper bound"
        )
    tol = 1e-12 * np.maximum(1.0, np.maximum(np.abs(lo_m), np.abs(hi_m)))
    for i in range(n):
        if lo[i] > hi[i]:
            raise ValueError(
                f"bounds: actuator {i}: lower bound {lo[i]:g} is above upper bound "
                f"{hi[i]:g}"
            )
        if lo[i] < lo_m[i] - tol[i] or hi[i] > hi_m[i] + tol[i]:
            raise ValueError(
                f"bounds: actuator {i}: [{lo[i]:g}, {hi[i]:g}] lies outside the robot's "
                f"constraints [{lo_m[i]:g}, {hi_m[i]:g}]"
            )
    return np.clip(lo, lo_m, hi_m), np.clip(hi, lo_m, hi_m), True


@eqx.filter_jit
def _from_unit(model, unit):
    q = jax.vmap(model.actuation_from_unit)(unit)
    return q, jax.vmap(model.is_admissible)(q)


@eqx.filter_jit
def _admissible(model, q):
    return jax.vmap(model.is_admissible)(q)


def draw_actuations(
    model: AbstractRobotModel, samples: int, *, scheme: str = "random", seed: int = 0,
    bounds=None,
) -> np.ndarray:
    """The admissible actuations a workspace run solves, shape (N, n_q).

    Deterministic in (`model`, `samples`, `scheme`, `seed`, `bounds`); see the module
    docstring for how bounds and non-box admissible sets are handled. N equals
    `samples` except for `scheme="grid"`, which takes the largest full grid of at most
    `samples` points (and only its admissible points when `bounds` are given).
    """
    samples = _check_samples(samples)
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {', '.join(SCHEMES)}; got {scheme!r}")
    n = model.num_actuators
    lo, hi, user = resolve_bounds(model, bounds)
    dtype = jnp.result_type(float)
    if n == 0:
        return np.zeros((samples, 0))
    if not user:
        unit = grid(samples, n) if scheme == "grid" else UnitSequence(scheme, n, seed).take(
            samples
        )
        q, ok = _from_unit(model, jnp.asarray(unit, dtype))
        q, ok = np.asarray(q, dtype=float), np.asarray(ok)
        if not ok.all():
            bad = int(np.flatnonzero(~ok)[0])
            raise RuntimeError(
                f"{type(model).__name__}.actuation_from_unit returned an inadmissible "
                f"actuation {q[bad].tolist()} for the unit point {unit[bad].tolist()}"
            )
        return q
    if scheme == "grid":
        q = lo + grid(samples, n) * (hi - lo)
        return q[np.asarray(_admissible(model, jnp.asarray(q, dtype)))]
    stream = UnitSequence(scheme, n, seed)
    accepted: list[np.ndarray] = []
    count, tried, limit = 0, 0, 100 * samples + 100_000
    while count < samples:
        block = max(1024, 2 * (samples - count))
        q = lo + stream.take(block) * (hi - lo)
        ok = np.asarray(_admissible(model, jnp.asarray(q, dtype)))
        tried += block
        accepted.append(q[ok])
        count += int(ok.sum())
        if tried >= limit and count < samples:
            raise ValueError(
                f"bounds: lower={lo.tolist()}, upper={hi.tolist()}: only {count} of "
                f"{tried} points in this box are admissible actuations of the "
                f"{type(model).__name__}"
            )
    return np.concatenate(accepted)[:samples]


def _check_samples(samples) -> int:
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)):
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    if samples <= 0:
        raise ValueError(f"samples must be a positive integer, got {samples}")
    return int(samples)


# --- solving a chunk ---------------------------------------------------------------------


_RESULT_FIELDS = _FIELDS[2:]  # what a solve fills in


# `solve_batch`'s smallest bucket (`min_bucket`) is a compiled program of its own, which
# pays off only in long runs. Measured on one core, 1,000 cold random Table 5.1 samples:
# the loaded model solved 3.4 s faster with buckets of 128, 32 and 8 than with 128 and
# 32, and compiled 20 s longer (first call 103 s against 80 s); the free-space model
# solved no faster (4.1 s both) and compiled 14 s longer. Runs of fewer samples than this
# (the demo's 1,000) use two bucket sizes.
_LONG_RUN = 6000
_MIN_BUCKET_SHORT, _MIN_BUCKET_LONG = 32, 4


class _Run:
    """The chunk loop: every chunk solved by [`ctr_jax.solve_batch`][] (which lets
    converged samples leave and retries only the hard ones), then written."""

    def __init__(self, model, load, integrator, newton, mesh, actuations, chunk, write,
                 bar):
        self.model, self.load, self.integrator, self.newton = model, load, integrator, newton
        self.devices = list(mesh.devices.flat)
        self.actuations, self.chunk = actuations, chunk
        self.min_bucket = (_MIN_BUCKET_LONG if actuations.shape[0] >= _LONG_RUN
                           else _MIN_BUCKET_SHORT)
        self.write, self.bar = write, bar
        self.solved = 0

    def chunk_actuations(self, k):
        start = k * self.chunk
        stop = min(start + self.chunk, self.actuations.shape[0])
        return start, stop, self.actuations[start:stop]

    def dispatch(self, k) -> dict[str, np.ndarray]:
        _, _, q = self.chunk_actuations(k)
        sol = solve_batch(self.model, q, self.load, integrator=self.integrator,
                          newton=self.newton, devices=self.devices,
                          min_bucket=self.min_bucket)
        return {name: np.array(getattr(sol, name)) for name in _RESULT_FIELDS}

    def run(self, todo: list[int]) -> None:
        for k in todo:
            start, stop, q = self.chunk_actuations(k)
            data = {"index": np.arange(start, stop, dtype=np.int64),
                    "actuation": np.array(q, dtype=float)}
            data.update(self.dispatch(k))
            data["iterations"] = data["iterations"].astype(np.int64)
            self.write(k, data)
            self.solved += stop - start
            self.bar.update(stop - start)
            _on_chunk_written(k)


@eqx.filter_jit
def _base_position(model, load):
    q = model.default_actuation()
    y0 = model.initial_state(model.initial_guess(q, load), q, load)
    return model.pose(y0)[0]


# --- the output folder -------------------------------------------------------------------


def _chunk_path(out: Path, k: int) -> Path:
    return out / CHUNKS / f"chunk-{k:06d}.npz"


def _write_atomic(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _write_json(path: Path, data) -> None:
    text = json.dumps(data, indent=2, sort_keys=True) + "\n"
    _write_atomic(path, lambda f: f.write(text.encode()))


def _write_chunk(out: Path, k: int, data: dict[str, np.ndarray]) -> None:
    _write_atomic(_chunk_path(out, k), lambda f: np.savez(f, **data))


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
    return data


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
    from . import __version__

    return __version__


def _prepare_folder(out: Path, settings: dict, resume: bool, base, robot_file) -> None:
    manifest = out / MANIFEST
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / CHUNKS).mkdir(exist_ok=True)
    except OSError as e:
        raise ValueError(
            f"out = {str(out)!r}: cannot create the output folder ({e.strerror or e})"
        ) from None
    for folder in (out, out / CHUNKS):  # before any solving, not at the first chunk
        reason = cannot_write(folder)
        if reason:
            raise ValueError(f"out = {str(out)!r}: the folder {folder} {reason}")
    if manifest.exists():
        if not resume:
            raise ValueError(
                f"out = {str(out)!r} already holds a workspace run ({MANIFEST}); pass "
                "resume=True (--resume) to finish it, or choose another folder"
            )
        try:
            old = json.loads(manifest.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{manifest}: cannot read the manifest ({e})") from None
        _check_manifest(manifest, old, settings)
        for tmp in (out / CHUNKS).glob(".chunk-*.tmp-*"):
            tmp.unlink(missing_ok=True)  # a write interrupted by a kill
        return
    if any((out / CHUNKS).glob("chunk-*.npz")):
        raise ValueError(
            f"out = {str(out)!r}: chunk files but no {MANIFEST}; not a run this can resume"
        )
    record = {
        "format_version": FORMAT_VERSION,
        "ctr_jax_version": _version(),
        "jax_version": jax.__version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "settings": settings,
        "fields": list(_FIELDS),
        "base_position": np.asarray(base).tolist(),
        "robot_file": None if robot_file is None else str(robot_file),
    }
    try:
        _write_json(manifest, record)
    except OSError as e:
        raise ValueError(
            f"out = {str(out)!r}: the output folder is not writable ({e.strerror or e})"
        ) from None


def _check_manifest(path: Path, old: dict, settings: dict) -> None:
    if old.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: format_version {old.get('format_version')!r}, this version "
            f"writes {FORMAT_VERSION}; start a new folder"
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
    """Read the samples of a (finished or partial) workspace run from its folder.

    **Arguments:**

    - `out`: the output folder of [`sample`][] or `ctr-jax workspace`.

    **Returns:** a [`WorkspaceResult`][] with the samples of every finished chunk. When
    some are missing (an interrupted run) or damaged (unreadable, or not the samples
    the chunk should hold), it says so: a `UserWarning` naming the chunks, and the
    result's `complete` is False and `missing_ranges()` lists the absent samples
    (`ctr-jax workspace ... --resume` solves them again).
    """
    out = Path(out)
    try:
        manifest = json.loads((out / MANIFEST).read_text())
    except FileNotFoundError:
        raise ValueError(f"{out}: no {MANIFEST}; not a workspace run") from None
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
        what = [f"{len(ks)} {kind} ({_chunk_list(ks)})"
                for kind, ks in (("missing", absent), ("damaged", damaged)) if ks]
        warnings.warn(
            f"{out}: {num - result.num_samples:,} of {num:,} samples are not in the "
            f"result; chunks {' and '.join(what)}; run the same workspace command "
            "with --resume to solve them", UserWarning, stacklevel=2)
    return result


def _chunk_list(ks: list[int], shown: int = 6) -> str:
    text = ", ".join(str(k) for k in ks[:shown])
    return text + (f", … ({len(ks) - shown} more)" if len(ks) > shown else "")


# --- progress -----------------------------------------------------------------------------


class Progress:
    """A one-line progress bar with samples per second and time remaining.

    **Arguments:**

    - `total`: samples in the run; `done`: already finished (a resumed run).
    - `enabled`: `None` draws only when `stream` is a terminal.
    - `stream`: default `sys.stderr`.
    """

    def __init__(self, total: int, done: int = 0, *, enabled: bool | None = None,
                 stream=None, label: str = "workspace", width: int = 28):
        self.stream = sys.stderr if stream is None else stream
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled, self.total, self.done, self.label = enabled, total, done, label
        self.width, self.start_done = width, done
        self.start = time.perf_counter()
        self._last_draw = 0.0
        self._draw(force=True)

    def rate(self) -> float:
        elapsed = time.perf_counter() - self.start
        return (self.done - self.start_done) / elapsed if elapsed > 0 else 0.0

    def update(self, n: int) -> None:
        self.done += n
        self._draw(force=self.done >= self.total)

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        filled = int(round(frac * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        rate = self.rate()
        if self.done == self.start_done:
            tail = "compiling..."
        else:
            remaining = (self.total - self.done) / rate if rate > 0 else float("inf")
            tail = f"{rate:,.0f} samples/s  ETA {_clock(remaining)}"
        return (f"{self.label} [{bar}] {self.done:,}/{self.total:,} {100 * frac:3.0f}%  "
                f"{tail}")

    def _draw(self, force=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last_draw < 0.1:
            return
        self._last_draw = now
        self.stream.write("\r" + self.line() + "\033[K")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def _on_chunk_written(k: int) -> None:
    """Called after chunk `k` is safely on disk (tests replace it to simulate a kill)."""


# --- the entry point ----------------------------------------------------------------------


def sample(
    model: AbstractRobotModel,
    samples: int,
    *,
    scheme: str = "random",
    seed: int = 0,
    bounds=None,
    load: Load | None = None,
    chunk_size: int = 1024,
    out=None,
    resume: bool = False,
    progress: bool | None = None,
    quiet: bool = False,
    devices=None,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    newton: Newton = DEFAULT_NEWTON,
    plot: bool = True,
    robot_file=None,
) -> WorkspaceResult:
    """Sample the workspace of `model`: solve it at `samples` admissible actuations.

    **Arguments:**

    - `model`: any robot model with actuators (its `actuation_bounds`,
      `actuation_from_unit` and `is_admissible` define what is sampled); a model without
      actuators is solved `samples` times at its one configuration.
    - `samples`: number of samples N > 0 (`"grid"`: the largest full grid of at most N).
    - `scheme`: `"random"` (uniform), `"sobol"`, `"halton"` or `"grid"`.
    - `seed`: makes `"random"` reproducible and shifts Sobol/Halton (see
      [`draw_actuations`][]).
    - `bounds`: `None` (the robot's own constraints) or `(lower, upper)` inside them,
      model order, SI units (NaN keeps the robot's bound); outside: `ValueError`.
    - `load`: a constant external [`Load`][] for every sample; default none.
    - `chunk_size`: samples per chunk file and jitted call (at most the run's size;
      the batch is padded to a multiple of the device count, so a run may be resumed
      on another number of devices).
    - `out`: output folder (see the module docstring), or `None` to keep everything in
      memory.
    - `resume`: finish the run in `out` (its manifest must match); a missing manifest
      starts a new run.
    - `progress`: draw a progress bar on stderr; `None`: only on a terminal.
    - `quiet`: no progress bar whatever `progress` says.
    - `devices`: JAX devices to shard over (a list, or a count); default all.
    - `integrator`, `newton`: solver settings, as for [`ctr_jax.solve`][].
    - `plot`: with `out`, also write `workspace.png`.
    - `robot_file`: recorded in the manifest (the command line passes its path).

    **Returns:** a [`WorkspaceResult`][] with every sample, failures included.

    Raises `ValueError` (naming the value) for N ≤ 0, an unknown scheme, bounds outside
    the robot's constraints, a bad chunk size, an unwritable `out`, or a resume whose
    manifest does not match.
    """
    samples = _check_samples(samples)
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or (
        chunk_size <= 0
    ):
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {', '.join(SCHEMES)}; got {scheme!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if resume and out is None:
        raise ValueError("resume=True needs the output folder `out` of the run to finish")
    load = Load() if load is None else load
    integrator = resolve_integrator(model, integrator)  # the manifest records the choice
    mesh = _mesh(devices)
    num_devices = mesh.devices.size
    lo, hi, user_bounds = resolve_bounds(model, bounds)
    actuations = draw_actuations(model, samples, scheme=scheme, seed=seed, bounds=bounds)
    num = actuations.shape[0]
    if num == 0:
        raise ValueError(
            f"bounds: lower={lo.tolist()}, upper={hi.tolist()}: no grid point of "
            f"{samples} is an admissible actuation"
        )
    chunk = min(int(chunk_size), num)  # samples per file, whatever the devices
    num_chunks = math.ceil(num / chunk)
    base = np.asarray(_base_position(model, load), dtype=float)

    writer = out is not None and jax.process_index() == 0
    out_path = None if out is None else Path(out)
    settings = _settings(model, samples, num, scheme, seed, (lo, hi), user_bounds, chunk,
                         load, integrator, newton)
    if writer:
        _prepare_folder(out_path, settings, resume, base, robot_file)

    parts: dict[int, dict[str, np.ndarray]] = {}
    todo = []
    for k in range(num_chunks):
        expected = np.arange(k * chunk, min((k + 1) * chunk, num))
        data = _read_chunk(out_path, k, expected) if (writer and resume) else None
        if data is not None:
            parts[k] = data
        else:
            todo.append(k)
    if jax.process_count() > 1:  # every process must run the same chunks
        from jax.experimental import multihost_utils

        mask = np.zeros(num_chunks, np.int32)
        mask[todo] = 1
        mask = np.asarray(multihost_utils.broadcast_one_to_all(mask))
        todo = [k for k in range(num_chunks) if mask[k]]

    done = sum(p["index"].shape[0] for p in parts.values())
    bar = Progress(num, done, enabled=False if quiet else progress)

    def write(k, data):
        parts[k] = data
        if writer:
            _write_chunk(out_path, k, data)

    loop = _Run(model, load, integrator, newton, mesh, actuations, chunk, write, bar)
    t0 = time.perf_counter()
    try:
        loop.run(todo)
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    solved = loop.solved

    result = _concatenate([parts[k] for k in sorted(parts)], base, model.num_actuators,
                          out_path, num)
    if writer:
        summary = result.summary()
        summary["this_run"] = {
            "samples_solved": solved,
            "seconds": elapsed,
            "samples_per_second": solved / elapsed if elapsed > 0 and solved else None,
            "devices": num_devices,
            "platform": mesh.devices.flat[0].platform,
        }
        _write_json(out_path / SUMMARY, summary)
        if plot:
            plot_workspace(result, out_path / PLOT,
                           title=f"{_robot_title(model, robot_file)} workspace")
    return result


# --- plot ---------------------------------------------------------------------------------


def plot_workspace(result: WorkspaceResult, path=None, *, title=None, max_points=50_000):
    """Draw the reachable tip positions: a 3D scatter and the x–z, y–z and x–y
    projections, converged tips coloured by distance from the base, failures marked
    with red crosses at the tip of their last Newton iterate.

    **Arguments:**

    - `result`: a [`WorkspaceResult`][].
    - `path`: write a PNG there if given.
    - `max_points`: draw at most this many points of each kind (evenly thinned).

    **Returns:** the matplotlib figure.
    """
    from .plot import _equal_3d, _matplotlib

    plt = _matplotlib()
    ok = result.converged
    tips = result.tip_position[ok]
    fails = result.last_iterate_tip_position[~ok]
    fails = fails[np.all(np.isfinite(fails), axis=1)]
    if tips.size:  # failures far outside the workspace would squash the plot
        lo, hi = tips.min(0), tips.max(0)
        margin = 0.25 * np.max(hi - lo) + 1e-9
        near = np.all((fails >= lo - margin) & (fails <= hi + margin), axis=1)
        fails = fails[near]
    tips, fails = _thin(tips, max_points), _thin(fails, max_points)
    dist = np.linalg.norm(tips - result.base_position, axis=1)
    n_fail = int(np.sum(~ok))

    fig = plt.figure(figsize=(11, 8))
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    views = [(0, 2, "x (m)", "z (m)"), (1, 2, "y (m)", "z (m)"), (0, 1, "x (m)", "y (m)")]
    axes2 = [fig.add_subplot(2, 2, i + 2) for i in range(3)]
    size = 4 if len(tips) > 2000 else 10
    sc = None
    if len(tips):
        sc = ax3.scatter(tips[:, 0], tips[:, 1], tips[:, 2], c=dist, s=size,
                         cmap="viridis", depthshade=False, label="converged")
    if len(fails):
        ax3.scatter(fails[:, 0], fails[:, 1], fails[:, 2], c="red", marker="x", s=18,
                    label=f"not converged ({n_fail}; last iterate)")
    for ax, (a, b, xl, yl) in zip(axes2, views):
        if len(tips):
            ax.scatter(tips[:, a], tips[:, b], c=dist, s=size, cmap="viridis",
                       linewidths=0)
        if len(fails):
            ax.scatter(fails[:, a], fails[:, b], c="red", marker="x", s=18)
        ax.plot(result.base_position[a], result.base_position[b], "k^", ms=6)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    pts = [p for p in (tips, fails, result.base_position[None]) if len(p)]
    _equal_3d(ax3, np.concatenate(pts))
    if len(tips) or len(fails):
        ax3.legend(loc="upper left", fontsize=8)
    if sc is not None:
        fig.colorbar(sc, ax=axes2[-1], label="distance from base (m)", shrink=0.8)
    head = title or "workspace"
    fig.suptitle(f"{head}: {result.num_samples:,} samples, {n_fail:,} not converged "
                 f"({100 * result.failure_rate:.1f} %)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def _thin(points: np.ndarray, limit: int) -> np.ndarray:
    if len(points) <= limit:
        return points
    return points[np.linspace(0, len(points) - 1, limit).astype(int)]


# --- demo ---------------------------------------------------------------------------------


def _robot_title(model, robot_file=None) -> str:
    """`table5_1 (ConcentricTubeRobot)`, or the model's type without a file."""
    name = type(model).__name__
    return name if robot_file is None else f"{Path(str(robot_file)).stem} ({name})"


def run_demo(out_dir="ctr-jax-demo", *, robot_file=None, samples: int | None = None,
             quiet: bool = False, resume: bool = True) -> WorkspaceResult:
    """A workspace run that writes `out_dir/workspace.png`: by default of a built-in
    robot (a nitinol rod actuated by its tip moment, under its own weight; 4000 Sobol
    samples, about half a minute on a laptop CPU, compilation included), or of the
    robot in `robot_file` (e.g. `robots/table5_1.toml`; 2000 samples by default;
    a concentric-tube robot under the free-space model, exact without load).

    **Arguments:**

    - `out_dir`: output folder; an earlier demo's is finished or, if complete, only
      summarised and plotted again (`resume`).
    - `robot_file`: a robot file to sample instead of the built-in robot.
    - `samples`: sample count (default: 4000 for the built-in robot, 2000 otherwise).
    - `quiet`: no progress bar.

    **Returns:** the [`WorkspaceResult`][].
    """
    if robot_file is None:
        from ._workspace_demo import demo_robot

        model, load, default_samples, title = demo_robot()
    else:
        from .robot_files import load_robot

        model, load, default_samples = load_robot(robot_file), Load(), 2000
        free_space = getattr(model, "free_space", None)
        if callable(free_space):
            # No load: the free-space torsion model (eqs. 3.19-3.25) is the loaded
            # model's exact zero-load case, with fewer states (faster to compile and
            # to run).
            model = free_space()
        title = _robot_title(model, robot_file)
    out = Path(out_dir)
    try:
        result = sample(model, samples or default_samples, scheme="sobol", load=load,
                        chunk_size=500, out=out, resume=resume, quiet=quiet, plot=False,
                        robot_file=robot_file)
    except _SettingsMismatch as e:
        raise ValueError(
            f"{out} holds another demo run, which this one cannot finish: {e.details}; "
            "choose another folder (--out) or delete this one"
        ) from None
    plot_workspace(result, out / PLOT, title=title)
    return result


__all__ = [
    "Progress",
    "WorkspaceResult",
    "add_workspace_parser",
    "cmd_workspace",
    "draw_actuations",
    "load_workspace",
    "plot_workspace",
    "resolve_bounds",
    "run_demo",
    "sample",
]
