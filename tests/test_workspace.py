"""Workspace sampling: admissible samples, reproducibility, resumable Zarr stores,
sharding, the Dask executor and lost processes, failures kept, clear errors.

Every solve here goes through one of four compiled chunk solvers (the moment-actuated
rod below with `INTEGRATOR` and chunks of `CHUNK`, the `Rod` with the command line's
defaults, the same in a two-device subprocess, and the demo robot of `demo_run` in
this process, in Dask workers and in killed subprocesses), so keep `CHUNK`, `demo_run`
and the settings unchanged when adding tests, and ask for at least `CHUNK` samples.
"""

import argparse
import io
import json
import math
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import zarr

import ctr_jax
from ctr_jax import AbstractRobotModel, workspace
from ctr_jax._core import batch
from ctr_jax.robot_files import load_robot
from ctr_jax.workspace import halton, sobol

CHUNK = 8
INTEGRATOR = ctr_jax.FixedStep(steps_per_segment=8)
LENGTH, DIAMETER, YOUNGS = 0.5, 2e-3, 200e9


class MomentRod(AbstractRobotModel):
    """A clamped rod whose actuation is the bending moment $[M_x, M_y]$ (base frame)
    applied at its tip, $|M_i| \\le$ `max_moment`. With `ordered`, also $M_x \\le M_y$:
    an admissible set that is not a box (like the ordered β of concentric tubes)."""

    rod: ctr_jax.Rod
    max_moment: jax.Array
    ordered: jax.Array  # a bool array, not a static flag: both variants share a compile

    @property
    def num_states(self):
        return self.rod.num_states

    @property
    def num_unknowns(self):
        return self.rod.num_unknowns

    @property
    def num_actuators(self):
        return 2

    def num_segments(self, load):
        return self.rod.num_segments(load)

    def transitions(self, q):
        return self.rod.transitions(q)

    def arc_length(self, q):
        return self.rod.arc_length(q)

    def initial_state(self, unknowns, q, load):
        return self.rod.initial_state(unknowns, q, load)

    def vector_field(self, s, y, q, load, segment):
        return self.rod.vector_field(s, y, q, load, segment)

    def jump(self, event, s, y, q, load):
        return self.rod.jump(event, s, y, q, load)

    def residual(self, y_end, q, load):
        actuated = jnp.concatenate([jnp.zeros(3, q.dtype), q, jnp.zeros(1, q.dtype)])
        return self.rod.residual(y_end, q, load) - actuated

    def residual_scale(self, q, load):
        return self.rod.residual_scale(q, load)

    def pose(self, y):
        return self.rod.pose(y)

    def actuation_bounds(self):
        return -self.max_moment * jnp.ones(2), self.max_moment * jnp.ones(2)

    def actuation_from_unit(self, unit):
        lo, hi = self.actuation_bounds()
        first = jnp.where(self.ordered, unit[0] * unit[1], unit[0])
        return lo + jnp.stack([first, unit[1]]) * (hi - lo)

    def is_admissible(self, q):
        lo, hi = self.actuation_bounds()
        inside = jnp.all((q >= lo) & (q <= hi))
        return inside & ((q[0] <= q[1]) | ~self.ordered)


def moment_rod(ordered=False, max_moment=0.2):
    rod = ctr_jax.Rod.from_material(LENGTH, DIAMETER, YOUNGS, poisson_ratio=0.3)
    return MomentRod(rod, jnp.asarray(max_moment), jnp.asarray(ordered))


def run(model, samples, **kwargs):
    kwargs.setdefault("chunk_size", CHUNK)
    kwargs.setdefault("integrator", INTEGRATOR)
    kwargs.setdefault("devices", 1)
    return workspace.sample(model, samples, **kwargs)


def assert_same(a, b, what):
    for field in ("index", "actuation", "converged", "iterations"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field),
                                      err_msg=f"{what}: {field}")
    for field in ("tip_position", "tip_rotation", "residual_norm"):
        np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=1e-12,
                                   atol=1e-15, err_msg=f"{what}: {field}")


# --- sequences and admissibility ----------------------------------------------------------


@pytest.mark.parametrize("dim", [1, 2, 6, 21])
def test_sequences_match_scipy(dim):
    qmc = pytest.importorskip("scipy.stats.qmc")
    np.testing.assert_array_equal(
        sobol(64, dim), qmc.Sobol(dim, scramble=False).random(64), err_msg="Sobol points"
    )
    np.testing.assert_allclose(
        halton(64, dim), qmc.Halton(dim, scramble=False).random(64), atol=1e-15,
        err_msg="Halton points",
    )
    np.testing.assert_array_equal(sobol(5, dim, start=59), sobol(64, dim)[59:],
                                  err_msg="Sobol points from an offset")


@pytest.mark.parametrize("scheme", ["random", "sobol", "halton", "grid"])
@pytest.mark.parametrize("bounds", [None, ([-0.1, -0.2], [0.2, 0.05])])
def test_every_sample_admissible(scheme, bounds):
    model = moment_rod(ordered=True)
    q = workspace.draw_actuations(model, 50, scheme=scheme, seed=3, bounds=bounds)
    expected = 49 if scheme == "grid" else 50
    if scheme == "grid" and bounds is not None:
        assert 0 < q.shape[0] <= expected, "grid points kept inside the bounds"
    else:
        assert q.shape == (expected, 2), "number of samples"
    ok = jax.vmap(model.is_admissible)(jnp.asarray(q))
    assert bool(jnp.all(ok)), "every sample is an admissible actuation"
    if bounds is not None:
        assert np.all(q >= np.array(bounds[0])) and np.all(q <= np.array(bounds[1])), (
            "every sample lies inside the user bounds"
        )
    if scheme != "grid":  # a space-filling sample covers the admissible set
        dense = workspace.draw_actuations(model, 4000, scheme="random", bounds=bounds)
        span, full = q.max(0) - q.min(0), dense.max(0) - dense.min(0)
        assert np.all(span > 0.6 * full), "samples spread over the admissible set"


def test_same_seed_same_samples():
    model = moment_rod()
    for scheme in ("random", "sobol", "halton"):
        a = workspace.draw_actuations(model, 40, scheme=scheme, seed=7)
        b = workspace.draw_actuations(model, 40, scheme=scheme, seed=7)
        c = workspace.draw_actuations(model, 40, scheme=scheme, seed=8)
        np.testing.assert_array_equal(a, b, err_msg=f"{scheme}: same seed")
        assert not np.allclose(a, c), f"{scheme}: another seed gives other samples"
    r1 = run(model, 16, seed=5)
    r2 = run(model, 16, seed=5)
    assert_same(r1, r2, "two runs with one seed")


# --- solving ------------------------------------------------------------------------------


def test_tip_moment_gives_circular_arcs():
    """A tip moment perpendicular to the rod bends it into a circular arc of curvature
    $|M|/EI$: the tip lies at chord $2\\sin(\\kappa\\ell/2)/\\kappa$ from the base."""
    model = moment_rod()
    traces = lambda: eqx.debug.get_num_traces(batch._newton_pass.__wrapped__)  # noqa: E731
    before = traces()
    result = run(model, 3 * CHUNK + 3, scheme="sobol")  # 4 chunks, the last one padded
    assert traces() - before <= 2, "one compiled pass per bucket size"
    assert result.num_samples == 3 * CHUNK + 3
    assert result.converged.all(), "every moment-actuated sample converges"
    np.testing.assert_array_equal(result.index, np.arange(result.num_samples))
    EI = float(model.rod.bending_torsion_stiffness[0])
    kappa = np.linalg.norm(result.actuation, axis=1) / EI
    chord = np.where(kappa > 0, 2 * np.sin(kappa * LENGTH / 2) / np.maximum(kappa, 1e-300),
                     LENGTH)
    np.testing.assert_allclose(np.linalg.norm(result.tip_position, axis=1), chord,
                               rtol=1e-5,  # 8 RK4 steps
                               err_msg="tip distance from the base (chord)")
    R = result.tip_rotation
    np.testing.assert_allclose(np.einsum("nij,nik->njk", R, R),
                               np.broadcast_to(np.eye(3), R.shape), atol=1e-6,
                               err_msg="tip rotations are orthonormal")
    np.testing.assert_allclose(result.last_iterate_tip_position, result.tip_position,
                               err_msg="last iterate of a converged sample is its tip")
    summary = result.summary()
    assert summary["failed"] == 0 and summary["failure_rate"] == 0.0
    assert summary["reach"] == pytest.approx(chord.max(), rel=1e-5), "reach"


# --- the output folder --------------------------------------------------------------------


def summary_of(out):
    return zarr.open_group(str(out), mode="r").attrs["summary"]


def test_output_store(tmp_path):
    """One Zarr store per run, chunked along the sample axis, settings and the robot
    in its attributes; readable with zarr and xarray alone."""
    xr = pytest.importorskip("xarray")
    model = moment_rod()
    out = tmp_path / "ws.zarr"
    result = run(model, 2 * CHUNK + 1, out=out, scheme="halton", seed=1)
    root = zarr.open(str(out), mode="r")
    record = root.attrs["ctr_jax"]
    settings = record["settings"]
    assert settings["scheme"] == "halton" and settings["seed"] == 1
    assert settings["samples"] == 2 * CHUNK + 1 and settings["chunk_size"] == CHUNK
    assert settings["bounds"]["lower"] == [-0.2, -0.2]
    assert settings["robot"]["type"] == "MomentRod", "the robot is described"
    assert "ctr_jax_version" in record and "zarr_version" in record, "versions recorded"
    assert root["tip_position"].chunks == (CHUNK, 3), "chunked along the sample axis"
    assert root["done"][:].tolist() == [True, True, True], "every chunk marked done"
    np.testing.assert_array_equal(root["index"][:], np.arange(2 * CHUNK + 1))
    np.testing.assert_array_equal(root["tip_position"][:], result.tip_position)
    np.testing.assert_array_equal(root["result"][:], 0, "result codes: all successful")
    ds = xr.open_zarr(str(out), consolidated=False)
    assert ds.sizes["sample"] == 2 * CHUNK + 1 and ds.sizes["actuator"] == 2
    assert ds["tip_rotation"].dims == ("sample", "row", "column")
    np.testing.assert_array_equal(ds["actuation"].values, result.actuation)
    assert ds.attrs["ctr_jax"]["settings"]["seed"] == 1
    summary = summary_of(out)
    assert summary["samples"] == 2 * CHUNK + 1 and summary["failed"] == 0
    assert summary["reach"] == pytest.approx(result.summary()["reach"])
    assert summary["this_run"]["executor"] == "local"
    box = np.array([summary["bounding_box"]["min"], summary["bounding_box"]["max"]])
    np.testing.assert_allclose(box, [result.tip_position.min(0),
                                     result.tip_position.max(0)], err_msg="bounding box")
    assert (tmp_path / "ws.png").stat().st_size > 10_000, "the plot, beside the store"
    assert_same(workspace.load_workspace(out), result, "reading the store back")


class Killed(Exception):
    pass


def test_killed_and_resumed_run_equals_uninterrupted(tmp_path, monkeypatch):
    model = moment_rod(ordered=True)
    n = 4 * CHUNK + 2  # 5 chunks
    reference = run(model, n, scheme="random", seed=11)

    out = tmp_path / "ws"

    def kill_after_two(k):
        if k == 1:
            raise Killed

    import ctr_jax.workspace._sample as sampling

    monkeypatch.setattr(sampling, "_on_chunk_written", kill_after_two)
    with pytest.raises(Killed):
        run(model, n, out=out, seed=11)
    monkeypatch.setattr(sampling, "_on_chunk_written", lambda k: None)
    root = zarr.open_group(str(out), mode="r+")
    assert root["done"][:].tolist() == [True, True, False, False, False]
    assert "summary" not in root.attrs
    # Reading the partial run returns what it has and says so.
    with pytest.warns(UserWarning, match=r"samples are not in the result; chunks 3 "
                      r"missing \(2, 3, 4\); run the same workspace command with --resume"):
        partial = workspace.load_workspace(out)
    assert not partial.complete and partial.num_samples == 2 * CHUNK
    assert partial.missing_ranges() == [(2 * CHUNK, n)]
    # A kill in the middle of chunk 2's write: its arrays written in part, no flag.
    root["index"][2 * CHUNK:3 * CHUNK] = np.arange(2 * CHUNK, 3 * CHUNK)
    root["tip_position"][2 * CHUNK:3 * CHUNK] = 0.0
    # A torn flag (an empty file) reads as not done: chunk 1 is redone.
    (out / "done" / "c" / "1").write_bytes(b"")
    with pytest.warns(UserWarning, match=r"4 missing \(1, 2, 3, 4\)"):
        partial = workspace.load_workspace(out)
    assert partial.missing_ranges() == [(CHUNK, n)]

    solved = []
    from ctr_jax.workspace._executors.base import ChunkJob

    solve = ChunkJob.solve

    def recording_solve(self, q, devices=None):
        solved.append(q.shape[0])
        return solve(self, q, devices)

    monkeypatch.setattr(ChunkJob, "solve", recording_solve)
    resumed = run(model, n, out=out, seed=11, resume=True)
    assert solved == [CHUNK, CHUNK, CHUNK, 2], "finished chunks are not solved again"
    assert_same(resumed, reference, "resumed run")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a complete run reads back without a warning
        whole = workspace.load_workspace(out)
    assert whole.complete and whole.missing_ranges() == []
    assert_same(whole, reference, "resumed store")

    # A lost chunk is redone, and only it.
    root["done"][1] = False
    solved.clear()
    again = run(model, n, out=out, seed=11, resume=True)
    assert solved == [CHUNK]
    assert_same(again, reference, "run resumed after losing a chunk")
    assert summary_of(out)["samples"] == n

    # Resuming a finished run solves nothing.
    solved.clear()
    run(model, n, out=out, seed=11, resume=True)
    assert solved == []


def write_npz_run(folder, result, settings_of):
    """A run in the `.npz` layout of earlier versions (`manifest.json`, one archive per
    chunk), from `result`, with every chunk but the last."""
    (folder / "chunks").mkdir(parents=True)
    manifest = {"format_version": 1, "settings": settings_of, "base_position": [0, 0, 0]}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    chunk, fields = settings_of["chunk_size"], ("index", "actuation", "tip_position",
                                                "tip_rotation", "converged",
                                                "residual_norm", "iterations",
                                                "last_iterate_tip_position")
    for k in range(math.ceil(result.num_samples / chunk) - 1):
        part = slice(k * chunk, (k + 1) * chunk)
        np.savez(folder / "chunks" / f"chunk-{k:06d}.npz",
                 **{f: getattr(result, f)[part] for f in fields})


def test_old_npz_runs_are_read_and_converted(tmp_path):
    model = moment_rod()
    n = 3 * CHUNK
    store = tmp_path / "new.zarr"
    reference = run(model, n, out=store, seed=4, plot=False)
    settings = zarr.open_group(str(store), mode="r").attrs["ctr_jax"]["settings"]
    old = tmp_path / "old"
    write_npz_run(old, reference, settings)
    with pytest.warns(UserWarning, match=r"1 missing \(2\)"):
        partial = workspace.load_workspace(old)
    assert partial.num_samples == 2 * CHUNK
    np.testing.assert_array_equal(partial.result, 0, "converged samples: result 0")
    with pytest.raises(ValueError, match="npz layout of earlier versions"):
        run(model, n, out=old, seed=4, resume=True)
    converted = workspace.convert_workspace(old, tmp_path / "converted.zarr")
    finished = run(model, n, out=converted, seed=4, resume=True, plot=False)
    assert_same(finished, reference, "an old run converted and finished")


def test_resume_checks_the_manifest(tmp_path):
    model = moment_rod()
    out = tmp_path / "ws"
    run(model, CHUNK, out=out, seed=1, plot=False)
    with pytest.raises(ValueError, match="already holds a workspace run"):
        run(model, CHUNK, out=out, seed=1)
    with pytest.raises(ValueError, match="seed: stored 1, now 2"):
        run(model, CHUNK, out=out, seed=2, resume=True)
    with pytest.raises(ValueError, match="samples"):
        run(model, 2 * CHUNK, out=out, seed=1, resume=True)
    # The message names each differing leaf (the robot's bounds here, then its hash).
    with pytest.raises(ValueError, match=r"bounds\.lower\[0\]: stored -0\.2, now -0\.1; .*"
                       r"and 1 more\)"):
        run(moment_rod(max_moment=0.1), CHUNK, out=out, seed=1, resume=True)
    # Bounds given equal to the robot's own are the same run.
    lo, hi, _ = workspace.resolve_bounds(model)
    again = run(model, CHUNK, out=out, seed=1, resume=True, bounds=(lo, hi), plot=False)
    assert again.complete and again.num_samples == CHUNK


def test_design_sweep_in_one_store(tmp_path):
    """A sweep over the moment limit: one store, a group per value, each run the
    workspace of that design; the reach plot beside the store."""
    values = [0.1, 0.2]
    out = tmp_path / "sweep.zarr"
    kwargs = dict(chunk_size=CHUNK, integrator=INTEGRATOR, devices=1, seed=2)
    result = workspace.sweep(lambda m: moment_rod(max_moment=m), values, CHUNK,
                             name="moment limit (N m)", out=out, **kwargs)
    root = zarr.open_group(str(out), mode="r")
    np.testing.assert_array_equal(root["parameter"][:], values)
    assert sorted(root.group_keys()) == ["run-000", "run-001"]
    for v, got in zip(values, result.runs):
        alone = run(moment_rod(max_moment=v), CHUNK, seed=2)
        assert_same(got, alone, f"the sweep's run at {v}")
        assert np.abs(got.actuation).max() <= v, "samples inside that design's limits"
    np.testing.assert_allclose(result.reach(), [r.summary()["reach"] for r in result.runs])
    assert (tmp_path / "sweep.png").stat().st_size > 5_000, "the reach plot"
    again = workspace.sweep(lambda m: moment_rod(max_moment=m), values, CHUNK, out=out,
                            name="moment limit (N m)", resume=True, plot=False, **kwargs)
    assert_same(again.runs[1], result.runs[1], "a finished sweep resumed")


# --- failures -----------------------------------------------------------------------------


def rod_toml(tmp_path) -> Path:
    path = tmp_path / "rod.toml"
    path.write_text(textwrap.dedent(f"""\
        type = "rod"
        [rod]
        length = {LENGTH}
        outer_diameter = {DIAMETER}
        youngs_modulus = {YOUNGS}
        poisson_ratio = 0.3
        """))
    return path


def test_failures_are_flagged_not_dropped(tmp_path):
    """An impossible load (NaN): every sample fails and every one is kept, in order,
    with `converged = False`, NaN tip pose and its residual, in memory and on disk."""
    rod = load_robot(rod_toml(tmp_path))
    out = tmp_path / "ws"
    bad = ctr_jax.Load(tip_force=(float("nan"), 0.0, 0.0))
    # Newton without continuation, as in the first pass of the command line's run
    # below: one compiled solver serves both tests.
    newton = ctr_jax.Newton(continuation=False, max_total_steps=20)
    result = workspace.sample(rod, CHUNK + 3, load=bad, chunk_size=CHUNK, out=out,
                              newton=newton)
    assert result.num_samples == CHUNK + 3, "failed samples are kept"
    np.testing.assert_array_equal(result.index, np.arange(CHUNK + 3))
    assert not result.converged.any(), "failures are flagged"
    assert np.isnan(result.tip_position).all(), "a failed sample reports no tip position"
    assert not np.any(result.residual_norm <= 1e-10), "a failure reports its residual"
    summary = summary_of(out)
    assert summary["failed"] == CHUNK + 3 and summary["failure_rate"] == 1.0
    assert summary["reach"] is None
    assert (tmp_path / "ws.png").exists(), "the plot is written even without a tip"
    assert np.all(zarr.open(str(out), mode="r")["result"][:] > 0), "why each one failed"
    on_disk = workspace.load_workspace(out)
    assert on_disk.num_samples == CHUNK + 3 and not on_disk.converged.any()

    # The same compiled solver without the impossible load: the rod at rest.
    fine = workspace.sample(rod, CHUNK, chunk_size=CHUNK, newton=newton)
    assert fine.converged.all()
    np.testing.assert_allclose(fine.tip_position, np.tile([0.0, 0.0, LENGTH], (CHUNK, 1)),
                               atol=1e-12, err_msg="a rod without load is straight")


def test_tight_budget_keeps_failures_in_place(tmp_path):
    """Under a tip force with a tight Newton budget some samples converge and some do
    not: every converged sample is a root (a single solve from its unknowns agrees to
    the last digit and needs no iteration), every failure stays in place, flagged."""
    model = moment_rod(max_moment=0.3)
    load = ctr_jax.Load(tip_force=(3.0, 0.0, -3.0))
    newton = ctr_jax.Newton(max_steps=2, continuation=False)
    n = 3 * CHUNK
    res = run(model, n, load=load, newton=newton, out=tmp_path / "ws")
    assert 0 < res.converged.sum() < n, "a mix of converged and failed samples"
    assert_same(workspace.load_workspace(tmp_path / "ws"), res, "the run on disk")
    failed = ~res.converged
    assert np.isnan(res.tip_position[failed]).all(), "no tip reported for a failure"
    assert np.all(res.residual_norm[failed] > 1e-10), "failures keep their residual"
    ok = np.flatnonzero(res.converged)
    # The workspace solves chunk by chunk with `solve_batch`.
    chunks = [ctr_jax.solve_batch(model, res.actuation[k: k + CHUNK], load,
                                  integrator=INTEGRATOR, newton=newton, devices=1)
              for k in range(0, n, CHUNK)]
    np.testing.assert_array_equal(np.concatenate([c.converged for c in chunks]),
                                  res.converged, "the workspace's solver")
    unknowns = np.concatenate([c.unknowns for c in chunks])
    again = jax.vmap(lambda q, u: ctr_jax.solve(model, q, load, guess=u, dense=False,
                                                integrator=INTEGRATOR))(
        jnp.asarray(res.actuation[ok]), jnp.asarray(unknowns[ok]))
    assert bool(np.all(again.converged)) and int(np.max(again.iterations)) == 0
    np.testing.assert_allclose(again.tip_position, res.tip_position[ok], atol=1e-15,
                               err_msg="a converged sample's tip is that of its root")
    summary = summary_of(tmp_path / "ws")
    assert summary["failed"] == int(failed.sum())
    assert summary["failure_rate"] == pytest.approx(failed.mean())


# --- sharding -----------------------------------------------------------------------------

_SHARDED_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
import jax
jax.config.update("jax_enable_x64", True)
assert len(jax.devices()) == 2, jax.devices()
import numpy as np
import test_workspace as t
r = t.run(t.moment_rod(ordered=True), {n}, devices=None, scheme="sobol", chunk_size=7)
np.savez({path!r}, **{{k: getattr(r, k) for k in ("index", "actuation", "tip_position",
         "tip_rotation", "converged", "residual_norm", "iterations")}})
"""


def test_sharded_equals_unsharded(tmp_path):
    n = 3 * CHUNK
    unsharded = run(moment_rod(ordered=True), n, scheme="sobol")
    if len(jax.devices()) >= 2:
        sharded = run(moment_rod(ordered=True), n, scheme="sobol", devices=2)
        assert_same(sharded, unsharded, "sharded over two devices")
        return
    path = tmp_path / "sharded.npz"
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        " --xla_force_host_platform_device_count=2").strip()
    env["JAX_PLATFORMS"] = "cpu"
    script = _SHARDED_SCRIPT.format(tests=str(Path(__file__).parent), n=n, path=str(path))
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with np.load(path) as f:
        # Chunks of 7 padded to 8 for two devices: another chunking, the same samples.
        for field in ("index", "actuation", "converged"):
            np.testing.assert_array_equal(f[field], getattr(unsharded, field),
                                          err_msg=f"sharded: {field}")
        for field in ("tip_position", "tip_rotation"):
            np.testing.assert_allclose(f[field], getattr(unsharded, field), rtol=1e-12,
                                       atol=1e-15, err_msg=f"sharded: {field}")


# --- progress -----------------------------------------------------------------------------


def test_progress_bar():
    stream = io.StringIO()
    bar = workspace.Progress(100, enabled=True, stream=stream)
    bar.update(40)
    bar.update(60)
    bar.close()
    text = stream.getvalue()
    assert "100/100" in text and "samples/s" in text and "ETA" in text
    quiet = io.StringIO()  # not a terminal: nothing drawn by default
    bar = workspace.Progress(100, stream=quiet)
    bar.update(100)
    bar.close()
    assert quiet.getvalue() == ""


def test_sample_is_quiet_when_asked(capsys):
    run(moment_rod(), CHUNK, progress=True, quiet=True)
    assert capsys.readouterr().err == ""
    run(moment_rod(), CHUNK, progress=True)
    assert "samples/s" in capsys.readouterr().err


# --- bad arguments ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(samples=0), "samples must be a positive integer, got 0"),
        (dict(samples=-5), "got -5"),
        (dict(samples=2.5), "got 2.5"),
        (dict(bounds=([-0.3, -0.1], [0.1, 0.1])),
         r"actuator 0: \[-0.3, 0.1\] lies outside"),
        (dict(bounds=([-0.1, -0.1], [0.1, 0.25])), r"actuator 1: .* \[-0.2, 0.2\]"),
        (dict(bounds=([0.1, -0.1], [-0.1, 0.1])), "lower bound 0.1 is above"),
        (dict(bounds=([0.1], [0.2])), "must have 2 entries"),
        (dict(scheme="latin"), "scheme must be one of .*'latin'"),
        (dict(chunk_size=0), "chunk_size must be a positive integer, got 0"),
        (dict(seed=-1), "seed must be a non-negative integer, got -1"),
        (dict(devices=99), "devices = 99"),
        (dict(resume=True), "resume=True needs the output folder"),
    ],
)
def test_bad_arguments(kwargs, message):
    kwargs = dict(kwargs)
    samples = kwargs.pop("samples", CHUNK)
    with pytest.raises(ValueError, match=message):
        run(moment_rod(), samples, **kwargs)


def test_bounds_without_admissible_points():
    model = moment_rod(ordered=True)  # M_x <= M_y: this box has no admissible point
    with pytest.raises(ValueError, match="admissible"):
        workspace.draw_actuations(model, 10, bounds=([0.1, -0.2], [0.2, 0.0]))


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(ValueError, match="a-file/ws.*cannot create the output folder"):
        run(moment_rod(), CHUNK, out=blocker / "ws")


# --- command line -------------------------------------------------------------------------
# The command's handlers, called in-process (the CLI's own module; the library does not
# re-export them).
from ctr_jax._workspace_cli import add_workspace_parser, cmd_workspace  # noqa: E402


def parse(argv):
    parser = argparse.ArgumentParser(prog="ctr-jax")
    add_workspace_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)


def test_command_line(tmp_path, capsys):
    robot = rod_toml(tmp_path)
    out = tmp_path / "cli"
    args = parse(["workspace", str(robot), "--samples", str(CHUNK), "--out", str(out),
                  "--chunk-size", str(CHUNK), "--tip-force", "0", "0", "0", "--quiet"])
    assert cmd_workspace(args) == 0
    printed = capsys.readouterr()
    assert "converged: 8" in printed.out and "samples/s" in printed.out
    assert printed.err == "", "--quiet draws no progress bar"
    assert zarr.open(str(out), mode="r").attrs["ctr_jax"]["robot_file"] == str(robot)
    args = parse(["workspace", str(robot), "--samples", str(CHUNK), "--out", str(out),
                  "--chunk-size", str(CHUNK), "--resume", "--quiet"])
    assert cmd_workspace(args) == 0, "resuming a finished run"


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--samples", "8", "--bounds", "0", "1"],
         "--bounds given 1 times; the robot has 0"),
    ],
)
def test_command_line_bad_arguments(tmp_path, extra, message):
    from ctr_jax.cli import CliError

    args = parse(["workspace", str(rod_toml(tmp_path)), "--out", str(tmp_path / "o"),
                  *extra])
    with pytest.raises(CliError, match=message):
        cmd_workspace(args)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--samples", "0"], "argument --samples/-n: 0: must be a positive integer"),
        (["--samples", "-3"], "argument --samples/-n: -3: must be a positive integer"),
        (["--samples", "8", "--chunk-size", "0"], "--chunk-size: 0: must be a positive"),
    ],
)
def test_command_line_counts_are_positive(tmp_path, capsys, extra, message):
    with pytest.raises(SystemExit) as exit_info:  # argparse's own error, status 2
        parse(["workspace", str(rod_toml(tmp_path)), "--out", str(tmp_path / "o"), *extra])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_command_line_unwritable_folder(tmp_path):
    from ctr_jax.cli import CliError

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    args = parse(["workspace", str(rod_toml(tmp_path)), "--samples", "8", "--out",
                  str(blocker / "out"), "--quiet"])
    with pytest.raises(CliError, match="cannot create the output folder"):
        cmd_workspace(args)


def test_grid_counts():
    assert workspace.draw_actuations(moment_rod(), 50, scheme="grid").shape == (49, 2)
    assert math.isclose(
        workspace.draw_actuations(moment_rod(), 9, scheme="grid")[4, 0], 0.0, abs_tol=1e-15
    ), "a 3×3 grid has the centre"


def test_a_robot_without_bounds_needs_them_from_the_user():
    """Tendon tensions have no upper limit: sampling asks for bounds (naming the
    actuators) instead of a traceback, samples inside the given box, and keeps only
    admissible tensions."""
    tendon = load_robot("tendon_prototype")
    with pytest.raises(ValueError, match=r"declares no actuation bounds.*tension_1 \(N\)"):
        workspace.draw_actuations(tendon, 4)
    lo, hi = np.zeros(6), np.full(6, 2.0)
    with pytest.raises(ValueError, match="actuator 2 has no finite bound"):
        workspace.resolve_bounds(tendon, (lo, [2.0, 2.0, None, 2.0, 2.0, 2.0]))
    q = workspace.draw_actuations(tendon, 50, bounds=(lo - 1.0, hi))
    assert q.shape == (50, 6)
    assert np.all(q >= 0.0) and np.all(q <= 2.0)


# --- executors and lost processes -----------------------------------------------------------
# On the built-in demo robot (its class is importable by worker processes), 10 chunks of
# 32 samples, one compiled chunk solver per process.

DEMO_SAMPLES, DEMO_CHUNK = 320, 32


def demo_run(**kwargs):
    model, load, _, _ = workspace.demo_robot()
    return workspace.sample(model, DEMO_SAMPLES, load=load, chunk_size=DEMO_CHUNK, seed=3,
                            quiet=True, plot=False,
                            integrator=ctr_jax.FixedStep(steps_per_segment=8), **kwargs)


@pytest.fixture(scope="module")
def demo_reference():
    """The demo run in this process, chunk after chunk on one device."""
    return demo_run(devices=1)


@pytest.fixture(scope="module")
def dask_cache(tmp_path_factory):
    """The workers' shared compilation cache (this process compiles afresh)."""
    return tmp_path_factory.mktemp("dask-cache")


def assert_every_sample_once(out, what):
    root = zarr.open_group(str(out), mode="r")
    assert root["done"][:].all(), f"{what}: every chunk is finished"
    np.testing.assert_array_equal(root["index"][:], np.arange(DEMO_SAMPLES),
                                  err_msg=f"{what}: every sample index exactly once")


@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None,
                                  env={"CTR_JAX_NO_CACHE": ""}) as cluster, \
            distributed.Client(cluster) as client:
        yield client


def test_dask_run_survives_a_killed_worker(dask_client, dask_cache, demo_reference,
                                           tmp_path, monkeypatch, caplog):
    """SIGKILL one of two workers while it solves a chunk: Dask runs that chunk again
    elsewhere, the run completes with every sample once, equal to the local run."""
    import signal

    import ctr_jax.workspace._sample as sampling

    finished, killed = [], []

    def kill_a_busy_worker(k):
        finished.append(k)
        if killed:
            return
        busy = [w for w, keys in sorted(dask_client.processing().items()) if keys]
        if busy:
            pids = dask_client.run(os.getpid, workers=busy[:1])
            killed.append(pids[busy[0]])
            os.kill(pids[busy[0]], signal.SIGKILL)

    monkeypatch.setattr(sampling, "_on_chunk_written", kill_a_busy_worker)
    out = tmp_path / "dask.zarr"
    executor = workspace.DaskExecutor(client=dask_client, compilation_cache=dask_cache)
    with caplog.at_level("WARNING", logger="ctr_jax.workspace"):
        result = demo_run(out=out, executor=executor)
    assert killed, "a worker was killed while it solved a chunk"
    assert sorted(finished) == list(range(DEMO_SAMPLES // DEMO_CHUNK)), (
        "each chunk reported finished once")
    assert "lost worker" in caplog.text, "the lost worker is logged"
    assert_every_sample_once(out, "run with a killed worker")
    assert_same(result, demo_reference, "Dask run with a killed worker")
    assert summary_of(out)["this_run"]["executor"] == "dask"


_KILLED_CLIENT = """
import os, signal, sys
sys.path.insert(0, {tests!r})
import jax
jax.config.update("jax_enable_x64", True)
import ctr_jax.workspace._sample as sampling
from ctr_jax import workspace
import test_workspace as t
{kill}
t.demo_run(out={out!r}, executor={executor})
"""
_KILL_AFTER_FIRST_CHUNK = """
sampling._on_chunk_written = lambda k: os.kill(os.getpid(), signal.SIGKILL)
"""
_KILL_AT_WRITE = """
import zarr
calls = [0]
setitem = zarr.Array.__setitem__
def killing_setitem(self, key, value):
    calls[0] += 1
    if calls[0] == {at}:
        os.kill(os.getpid(), signal.SIGKILL)
    setitem(self, key, value)
zarr.Array.__setitem__ = killing_setitem
"""


def run_killed(tmp_path, kill, executor):
    out = tmp_path / "killed.zarr"
    script = _KILLED_CLIENT.format(tests=str(Path(__file__).parent), kill=kill,
                                   out=str(out), executor=executor)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert proc.returncode == -9, proc.stderr[-3000:]
    return out


def test_killed_dask_client_is_resumed(dask_client, dask_cache, demo_reference, tmp_path):
    """The client of a Dask run killed (SIGKILL) after its first chunk; the cluster
    goes on (tasks already running finish their chunks); resuming solves the rest."""
    address = dask_client.scheduler.address
    out = run_killed(tmp_path, _KILL_AFTER_FIRST_CHUNK,
                     f"workspace.DaskExecutor(scheduler={address!r}, "
                     f"compilation_cache={str(dask_cache)!r})")
    done = zarr.open_group(str(out), mode="r")["done"][:]
    assert 0 < done.sum() < done.size, "killed in the middle of the run"
    executor = workspace.DaskExecutor(client=dask_client, compilation_cache=dask_cache)
    result = demo_run(out=out, executor=executor, resume=True)
    assert_every_sample_once(out, "resumed after a killed client")
    assert_same(result, demo_reference, "Dask run resumed after a killed client")


def test_local_run_killed_at_a_random_moment(demo_reference, tmp_path):
    """kill -9 of a local run at a random one of its array writes (inside a chunk's
    write, or between chunks); resuming finishes it, equal to an uninterrupted run."""
    from ctr_jax.workspace import _store

    writes = (DEMO_SAMPLES // DEMO_CHUNK) * (len(_store.FIELDS) + 1)  # arrays, then flag
    at = int(np.random.default_rng().integers(1, writes + 1))
    out = run_killed(tmp_path, _KILL_AT_WRITE.format(at=at), "None")
    result = demo_run(out=out, resume=True, devices=1)
    assert_every_sample_once(out, f"resumed after a kill at write {at}")
    assert_same(result, demo_reference, f"local run killed at write {at}, resumed")


def test_dask_task_that_raises_is_retried_then_fails(dask_client, dask_cache, tmp_path,
                                                      caplog):
    from ctr_jax.workspace._executors.base import ChunkJob

    model, load, _, _ = workspace.demo_robot()
    job = ChunkJob(model, load, ctr_jax.FixedStep(steps_per_segment=8), ctr_jax.Newton(),
                   DEMO_CHUNK, str(tmp_path / "never.zarr"))
    executor = workspace.DaskExecutor(client=dask_client, compilation_cache=dask_cache,
                                      max_attempts=2)
    bad = np.zeros((4, 5))  # not the robot's two actuators: the task raises
    with caplog.at_level("WARNING", logger="ctr_jax.workspace"), \
            pytest.raises(RuntimeError, match=r"chunk 0 failed 2 times; last: ValueError"):
        executor.run(job, [0], lambda k: (0, bad), lambda done: pytest.fail("finished"))
    assert "chunk 0 failed (ValueError" in caplog.text
    assert "submitting it again (attempt 2 of 2)" in caplog.text


def test_command_line_executor_flags(tmp_path, monkeypatch, capsys):
    pytest.importorskip("distributed")
    seen = {}

    def fake_sample(model, samples, **kwargs):
        seen.update(kwargs)
        raise Killed

    monkeypatch.setattr(workspace, "sample", fake_sample)
    base = ["workspace", str(rod_toml(tmp_path)), "--samples", "8", "--out",
            str(tmp_path / "o.zarr")]
    with pytest.raises(Killed):
        cmd_workspace(parse([*base, "--scheduler", "tcp://127.0.0.1:1",
                             "--compilation-cache", str(tmp_path / "c")]))
    executor = seen["executor"]
    assert isinstance(executor, workspace.DaskExecutor)
    assert executor.scheduler == "tcp://127.0.0.1:1" and executor.workers is None
    assert executor.compilation_cache == str(tmp_path / "c")
    with pytest.raises(Killed):
        cmd_workspace(parse([*base, "--workers", "3"]))
    assert seen["executor"].workers == 3
    with pytest.raises(Killed):
        cmd_workspace(parse(base))
    assert seen["executor"] is None, "the local executor by default"
    with pytest.raises(SystemExit):
        parse([*base, "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"])
    assert "not allowed with argument" in capsys.readouterr().err


def test_dask_executor_needs_its_extra(tmp_path, monkeypatch):
    from ctr_jax.cli import CliError

    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed
    with pytest.raises(ImportError, match=r'pip install "ctr_jax\[distributed\]"'):
        workspace.DaskExecutor(2)
    args = parse(["workspace", str(rod_toml(tmp_path)), "--samples", "8", "--out",
                  str(tmp_path / "o"), "--workers", "2"])
    with pytest.raises(CliError, match=r"ctr_jax\[distributed\]"):
        cmd_workspace(args)
    with pytest.raises(ValueError, match="give one of workers, scheduler or client"):
        workspace.DaskExecutor()
