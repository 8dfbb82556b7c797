"""Side by side: a peer C++ concentric-tube code and ctr-jax, on the peer's own robot.

The peer is the TIMClab-CAMI code (Boyer et al., RA-L 2024; GPL-3): the loaded model,
Gauss–Newton shooting, RK4 with a fixed number of steps per segment, the Jacobian by
finite differences. It is never part of this project: it is built outside the
repository (see `/work/shared/peers/README.md`: `build.sh SRC OUT 1 2 4 8` builds
`OUT/peer_s<k>_nofloor`, k RK4 steps per segment, exact segment lengths) and this
script calls its binary. Without the binary it says so and exits 0.

    python benchmarks/peer_ctr.py                      # 2 cores: ~1.5 min + compiling
    python benchmarks/peer_ctr.py --cache-dir ~/.cache/peer_ctr_jit   # compile once
    python benchmarks/peer_ctr.py --force              # a 0.5 N tip force (+x, base frame)
    python benchmarks/peer_ctr.py --peer-dir /work/peer-build --samples 400 --chain 1000

The robot is `benchmarks/robots/timclab.toml` (the peer's default robot written as a
ctr-jax robot file). Both codes use 4 RK4 steps per segment (`--steps`), on the same
seeded random admissible configurations (α uniform in (−π, π], β admissible, the
project's `benchmarks/concentric.py:random_actuations`), and measure, in one run:

- cold random solves per second (zero initial guess for both; ctr-jax adds its
  continuation when Newton fails, the peer its torsion-sign retry) and the fraction
  converged; ctr-jax batched (`ctr_jax.solve_batch` if present, else a jitted
  `jax.vmap` of `solve`);
- warm-chained solves per second along a path through the random configurations
  (each solve warm-started from the previous converged one; ctr-jax: a jitted
  `solve(..., guess=..., dense=False)`, one call per configuration);
- at the peer's four nominal configurations (U, Fx, T, TFx of its harness): cold and
  warm single-solve latency and warm solve + Jacobian latency (ctr-jax:
  `ctr_jax.realtime_solver` if present and usable, else `ctr_jax.jacobians`,
  derivative propagation; also `realtime_solver(..., jacobians=False)` when present);
  medians of `--reps` calls, the least over `--rounds` rounds;
- each on one core (processes pinned with `sched_setaffinity`, the peer with
  `OMP_NUM_THREADS=1`) and on two: the peer with `OMP_NUM_THREADS=2` (its OpenMP
  loop over the finite-difference integrations) and, for both codes, two pinned
  processes on the two halves of the rows, started together;
- tip agreement: max |tip_peer − tip_ctrjax| over configurations both converged on,
  and of each against a ctr-jax reference at 64 RK4 steps per segment (cold solves);
  how many of each code's solutions lie on another branch (tip more than 1 mm from the
  reference's).

Ratios are taken in the same run (ctr-jax / peer for rates, peer / ctr-jax for
latencies: > 1 means ctr-jax is faster); the rates are the best of `--rounds` rounds in
which the peer and ctr-jax take turns, so that a change in the machine's load hits
both, and one-core runs alternate between the two cores (the peer's OpenMP run: the
first round only). Compile time is reported apart, every function is warmed up before
it is timed, every timing ends with `jax.block_until_ready`. ctr-jax runs in two
pinned worker processes (one per core) that compile at once, sharing a persistent
compilation cache in a temporary folder (`--cache-dir` keeps one; compile times are
then cache loads, as the output says), and then wait for commands, so that nothing
else of this script runs while anything is timed. The load average of the machine is
recorded with the results.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROBOT = HERE / "robots" / "timclab.toml"
DEFAULT_JSON = HERE / "results" / "peer_ctr.json"
BRANCH_M = 1e-3  # a tip this far from the reference's: another equilibrium branch
REF_STEPS = 64
TIP_FORCE = (0.5, 0.0, 0.0)  # --force: the peer harness's "Fx" load
# The peer harness's nominal configurations (peer_bench.cpp), ctr-jax order [α; β].
NOMINAL = (
    ("U", (0.0, 0.0, 0.0, -0.3, -0.2, -0.1), (0.0, 0.0, 0.0)),
    ("Fx", (0.0, 0.0, 0.0, -0.3, -0.2, -0.1), (0.5, 0.0, 0.0)),
    ("T", (0.0, 1.0, -1.0, -0.3, -0.2, -0.1), (0.0, 0.0, 0.0)),
    ("TFx", (0.0, 1.0, -1.0, -0.3, -0.2, -0.1), (0.5, 0.0, 0.0)),
)


# --- configurations ------------------------------------------------------------------


def configurations(model_lengths, num, seed):
    """`num` random admissible actuations [α; β]: α uniform in (−π, π], β admissible
    (`benchmarks/concentric.py:random_actuations`, whose α in [−π, π) is negated)."""
    sys.path.insert(0, str(HERE))
    from concentric import random_actuations

    class _Lengths:  # what random_actuations reads from a model
        lengths = np.asarray(model_lengths)
        num_tubes = len(model_lengths)

    q = random_actuations(_Lengths, num, seed=seed)
    k = len(model_lengths)
    q[:, :k] = -q[:, :k]
    return q


def chain_path(model_lengths, num, seed, d_alpha, d_beta):
    """A path of `num` actuations through random admissible waypoints, each leg cut in
    steps of at most `d_alpha` rad and `d_beta` m (the admissible set is convex, so
    every point is admissible)."""
    k = len(model_lengths)
    out, w = [], 0
    way = configurations(model_lengths, 64, seed)
    while sum(len(x) for x in out) < num:
        a, b = way[w % len(way)], way[(w + 1) % len(way)]
        w += 1
        d = b - a
        m = int(np.ceil(max(np.max(np.abs(d[:k])) / d_alpha,
                            np.max(np.abs(d[k:])) / d_beta, 1)))
        out.append(a + np.outer(np.arange(m) / m, d))
    return np.concatenate(out)[:num]


# --- the peer ------------------------------------------------------------------------


def _pin(cores):
    return (lambda: os.sched_setaffinity(0, set(cores))) if cores else None


def _peer_env(threads):
    env = dict(os.environ)
    env["OMP_NUM_THREADS"] = str(threads)
    return env


def peer_file(binary, rows_file, mode, work, parts, threads, tag):
    """Run `peer file IN OUT mode` on `parts` = [(a, b, cores), ...] at once; returns
    (solves/s over all rows, table (rows, 11) in row order, wall seconds per part)."""
    procs = []
    for j, (a, b, cores) in enumerate(parts):
        out = work / f"peer_{tag}_{mode}_{j}.txt"
        log = open(work / f"peer_{tag}_{mode}_{j}.log", "w")
        p = subprocess.Popen([str(binary), "file", str(rows_file), str(out), mode, str(a), str(b)],
                             stdout=log, stderr=subprocess.STDOUT, env=_peer_env(threads),
                             preexec_fn=_pin(cores))
        procs.append((p, out, log))
    tables, walls = [], []
    for p, out, log in procs:
        if p.wait() != 0:
            raise RuntimeError(f"peer exited with {p.returncode}; see {log.name}")
        log.close()
        head = out.read_text().splitlines()[0].split()
        walls.append(float(head[head.index("wall_s") + 1]))
        tables.append(np.atleast_2d(np.loadtxt(out, comments="#")))
    table = np.concatenate(tables)
    return len(table) / max(walls), table, walls


def peer_summary(rate, table, walls):
    it, t = table[:, 1], table[:, 2]
    ok = it >= 0
    return {"solves_per_s": rate, "converged": float(ok.mean()),
            "failures": int((~ok).sum()), "median_us": float(np.median(t)),
            "failed_rows_s": float(t[~ok].sum() * 1e-6),  # time spent on the failures
            # per process: converged rows over the time spent on them
            "converged_rows_per_s_per_process": float(ok.sum() / max(t[ok].sum() * 1e-6, 1e-12)),
            "mean_iterations": float(it[ok].mean()) if ok.any() else float("nan"),
            "wall_s": walls}


def peer_nominal(binary, work, reps, cores):
    out = work / "peer_nominal.json"
    with open(work / "peer_nominal.log", "w") as log:
        subprocess.run([str(binary), "nominal", str(out), str(reps)], stdout=log,
                       stderr=subprocess.STDOUT, env=_peer_env(1), preexec_fn=_pin(cores),
                       check=True)
    return json.loads(out.read_text())


# --- ctr-jax (in worker processes) ---------------------------------------------------


def _jax_setup(cache_dir):
    import jax

    jax.config.update("jax_enable_x64", True)
    if cache_dir:
        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return jax


def _batch_solver(model, load, integrator, chunk):
    """`fn(q (N, n_q)) -> dict of numpy arrays` for cold batched solves, and its name."""
    import jax
    import jax.numpy as jnp

    import ctr_jax

    if hasattr(ctr_jax, "solve_batch"):
        def run(q):
            r = ctr_jax.solve_batch(model, q, load, integrator=integrator)
            r = jax.block_until_ready(r)
            out = {k: np.asarray(getattr(r, k)) for k in
                   ("tip_position", "converged", "iterations", "unknowns")}
            if hasattr(r, "phase"):
                out["phase"] = np.asarray(r.phase)
            return out

        return run, "ctr_jax.solve_batch"

    vm = jax.jit(jax.vmap(lambda q: ctr_jax.solve(model, q, load, integrator=integrator,
                                                  dense=False)))

    def run(q):
        n = len(q)
        pad = -n % chunk
        qp = np.concatenate([q, np.repeat(q[-1:], pad, axis=0)]) if pad else q
        parts = []
        for i in range(0, len(qp), chunk):  # fixed chunk shape: one compilation
            parts.append(vm(jnp.asarray(qp[i:i + chunk])))
        parts = jax.block_until_ready(parts)
        return {k: np.concatenate([np.asarray(getattr(p, k)) for p in parts])[:n] for k in
                ("tip_position", "converged", "iterations", "unknowns")}

    return run, f"jax.jit(jax.vmap(solve)), chunks of {chunk}"


def _step_solver(model, integrator):
    """Jitted warm single solve: `(q, tip force, guess) -> (tip, converged, iterations,
    next guess)`; the next guess is the solution's unknowns, or `guess` when it failed.
    (`jax.jit` of arrays only: less dispatch work per call than a pytree argument.)"""
    import jax
    import jax.numpy as jnp

    import ctr_jax

    @jax.jit
    def step(q, tip_force, guess):
        load = ctr_jax.Load(tip_force=tip_force)
        s = ctr_jax.solve(model, q, load, guess=guess, integrator=integrator, dense=False)
        return (s.tip_position, s.converged, s.iterations,
                jnp.where(s.converged, s.unknowns, guess))

    return step


def _jacobian_fn(R, body):
    """dp/dq in the peer's column order [β; α] (its J = diag(R, R) · body twist)."""
    Jp = np.asarray(R) @ np.asarray(body)[:3]
    n = Jp.shape[1] // 2
    return np.concatenate([Jp[:, n:], Jp[:, :n]], axis=1)


def _solve_j(model, integrator):
    """`(fn(q, tip force, guess) -> (tip, converged, unknowns, tip rotation, body
    Jacobian)), name)`: a warm solve + Jacobian, `ctr_jax.realtime_solver` when there is
    one (its `step(q, tip_wrench, guess)`), else `ctr_jax.jacobians` under `jax.jit`."""
    import jax
    import jax.numpy as jnp

    import ctr_jax

    q0 = jnp.asarray(NOMINAL[0][1])
    g0 = model.initial_guess(q0, ctr_jax.Load())
    reason = None
    if hasattr(ctr_jax, "realtime_solver"):
        try:
            solver = ctr_jax.realtime_solver(model, integrator=integrator)
            zeros3 = jnp.zeros(3)

            def fn(q, tip_force, guess):
                r = solver(q, jnp.concatenate([tip_force, zeros3]), guess)  # donates guess
                r = jax.block_until_ready(r)
                return r.tip_position, r.converged, r.unknowns, r.tip_rotation, r.body_jacobian

            fn(q0, jnp.zeros(3), jnp.array(g0))
            return fn, "ctr_jax.realtime_solver"
        except Exception as e:  # an API this script does not know: say so, fall back
            reason = f"ctr_jax.realtime_solver not usable here: {e!r}"[:300]

    def jac(q, tip_force, guess):
        return ctr_jax.jacobians(model, q, ctr_jax.Load(tip_force=tip_force), guess=guess,
                                 integrator=integrator, method="propagation")

    jitted = jax.jit(jac)
    try:
        jax.block_until_ready(jitted(q0, jnp.zeros(3), g0))
        call, name = jitted, "ctr_jax.jacobians(method='propagation') under jax.jit"
    except Exception:
        call, name = jac, "ctr_jax.jacobians(method='propagation')"

    def fn(q, tip_force, guess):
        r = jax.block_until_ready(call(q, tip_force, guess))
        return r.tip_position, r.converged, r.unknowns, r.tip_rotation, r.body_jacobian

    return fn, name + (f" ({reason})" if reason else "")


class _Server:
    """A ctr-jax process: compiles what it is told at start, then answers commands, one
    JSON line each on stdin (`{"do": ..., ...}`), with `RESULT {json}` on stdout;
    arrays go to the `.npz` file a command names."""

    def __init__(self, task):
        if task.get("cores"):
            os.sched_setaffinity(0, set(task["cores"]))  # before XLA starts its threads
        t0 = time.perf_counter()
        self.jax = _jax_setup(task.get("cache_dir"))
        import jax.numpy as jnp

        import ctr_jax

        self.jnp, self.ctr_jax = jnp, ctr_jax
        self.model = ctr_jax.load_robot(task["robot"])
        self.integ = ctr_jax.FixedStep(steps_per_segment=task["steps"])
        self.load = ctr_jax.Load(tip_force=task["tip_force"])
        self.f = jnp.asarray(task["tip_force"], dtype=float)
        self.chunk = task["chunk"]
        self.warm_rows = task.get("warm_rows")
        self.zeros = self.model.initial_guess(jnp.zeros(self.model.num_actuators), self.load)
        self.info = {"import_s": time.perf_counter() - t0, "compile_s": {}}
        for what in task["compile"]:
            t0 = time.perf_counter()
            getattr(self, "_compile_" + what)()
            self.info["compile_s"][what] = time.perf_counter() - t0

    def _warm_step(self, step, n=20):
        q = self.jnp.asarray(NOMINAL[2][1])
        for _ in range(n):
            self.jax.block_until_ready(step(q, self.f, self.zeros))

    def _compile_batch(self):
        self.batch, self.info["batch_method"] = _batch_solver(self.model, self.load,
                                                              self.integ, self.chunk)
        if self.info["batch_method"] == "ctr_jax.solve_batch" and self.warm_rows:
            rows = np.load(self.warm_rows)  # a few bucket shapes: those these rows need
        else:
            rows = np.asarray([c[1] for c in NOMINAL] * self.chunk)[: self.chunk]
        self.batch(rows)  # the first call (fixed chunk shape: the one compilation)
        self.batch(rows[: self.chunk])

    def _compile_step(self):
        self.step = _step_solver(self.model, self.integ)
        self._warm_step(self.step)

    def _compile_solve_j(self):
        self.solve_j, self.info["solve_J_method"] = _solve_j(self.model, self.integ)
        self.rt_solve = None
        if self.info["solve_J_method"] == "ctr_jax.realtime_solver":
            # also its warm solve without J (an extra, beside the jitted `solve`)
            rt = self.ctr_jax.realtime_solver(self.model, integrator=self.integ,
                                              jacobians=False)
            z6 = self.jnp.zeros(6)
            self.rt_solve = lambda q, f, g: rt(q, self.jnp.concatenate([f, z6[3:]]), g)
            self.jax.block_until_ready(self.rt_solve(self.jnp.asarray(NOMINAL[0][1]),
                                                     z6[:3], self.jnp.array(self.zeros)))

    def _compile_reference(self):
        self.ref_step = _step_solver(self.model, self.ctr_jax.FixedStep(
            steps_per_segment=REF_STEPS))
        self._warm_step(self.ref_step, 2)

    # commands
    def prepare(self, what):
        getattr(self, "_compile_" + what)()
        return {}

    def cold(self, rows, arrays):
        q = np.load(rows)
        if self.info["batch_method"] == "ctr_jax.solve_batch":
            self.batch(q)  # it may compile per shape: warm up on these rows
        t0 = time.perf_counter()
        r = self.batch(q)
        wall = time.perf_counter() - t0
        np.savez(arrays, tip=r["tip_position"], ok=r["converged"],
                 phase=r.get("phase", np.zeros(0)))
        phases = ({str(int(k)): int(v) for k, v in zip(*np.unique(r["phase"], return_counts=True))}
                  if "phase" in r else None)
        return {"solves_per_s": len(q) / wall, "wall_s": wall, "rows": len(q),
                "phases": phases,
                "converged": float(r["converged"].mean()),
                "failures": int((~r["converged"]).sum()),
                "mean_iterations": float(r["iterations"].mean())}

    def _chain(self, step, q):
        jax, jnp = self.jax, self.jnp
        g = self.zeros
        ts, tips, oks, its = [], [], [], []
        for qi in q:
            qi = jnp.asarray(qi)
            t0 = time.perf_counter()
            tip, ok, it, g = jax.block_until_ready(step(qi, self.f, g))
            ts.append(time.perf_counter() - t0)
            tips.append(tip)
            oks.append(ok)
            its.append(it)
        return np.asarray(ts), np.asarray(tips), np.asarray(oks), np.asarray(its)

    def chain(self, rows, arrays):
        q = np.load(rows)
        ts, tips, oks, its = self._chain(self.step, q)
        np.savez(arrays, tip=tips, ok=oks)
        wall = float(ts.sum())
        return {"solves_per_s": len(q) / wall, "wall_s": wall, "rows": len(q),
                "median_us": 1e6 * float(np.median(ts)), "converged": float(oks.mean()),
                "failures": int((~oks).sum()), "mean_iterations": float(its.mean())}

    def reference(self, rows, arrays):
        """Cold single solves at REF_STEPS steps per segment (untimed)."""
        q = np.load(rows)
        jax, jnp = self.jax, self.jnp
        tips, oks = [], []
        t0 = time.perf_counter()
        for qi in q:
            tip, ok, _, _ = jax.block_until_ready(
                self.ref_step(jnp.asarray(qi), self.f, self.zeros))
            tips.append(tip)
            oks.append(ok)
        np.savez(arrays, tip=np.asarray(tips), ok=np.asarray(oks))
        return {"wall_s": time.perf_counter() - t0}

    def nominal(self, reps):
        """Cold, warm (from its own solution) and warm solve + J medians at the nominal
        configurations, as the peer harness measures them."""
        jax, jnp = self.jax, self.jnp
        out = []
        for name, q, f in NOMINAL:
            q, ld = jnp.asarray(q), jnp.asarray(f, dtype=float)
            tc = []
            for _ in range(reps):
                t0 = time.perf_counter()
                tip_c, ok_c, it_c, g = jax.block_until_ready(self.step(q, ld, self.zeros))
                tc.append(time.perf_counter() - t0)
            tw = []
            for _ in range(reps):
                t0 = time.perf_counter()
                tip, ok, it_w, _ = jax.block_until_ready(self.step(q, ld, g))
                tw.append(time.perf_counter() - t0)
            twj, gj = [], jnp.array(g)  # each call warm-started from the previous one
            for _ in range(reps):
                t0 = time.perf_counter()
                tip_j, ok_j, gj, R, body = self.solve_j(q, ld, gj)
                twj.append(time.perf_counter() - t0)
            J = _jacobian_fn(R, body)
            trt, gr = [], jnp.array(g)
            for _ in range(reps if self.rt_solve else 0):
                t0 = time.perf_counter()
                gr = jax.block_until_ready(self.rt_solve(q, ld, gr)).unknowns
                trt.append(time.perf_counter() - t0)
            out.append({"name": name, "cold_converged": bool(ok_c),
                        "cold_iterations": int(it_c),
                        "cold_median_us": 1e6 * float(np.median(tc)),
                        "warm_iterations": int(it_w),
                        "warm_median_us": 1e6 * float(np.median(tw)),
                        "warm_J_median_us": 1e6 * float(np.median(twj)),
                        "realtime_warm_no_J_median_us": (1e6 * float(np.median(trt))
                                                         if trt else None),
                        "tip": np.asarray(tip).tolist(), "J_row0": np.asarray(J)[0].tolist()})
        return out

    def serve(self):
        print("RESULT " + json.dumps(self.info), flush=True)
        for line in sys.stdin:
            cmd = json.loads(line)
            do = cmd.pop("do")
            if do == "quit":
                return
            print("RESULT " + json.dumps(getattr(self, do)(**cmd)), flush=True)


class Worker:
    """The main process's handle on a `_Server` subprocess."""

    def __init__(self, task, work, name):
        self.name, self.work = name, work
        path = work / f"{name}.task.json"
        path.write_text(json.dumps(task))
        self.err = open(work / f"{name}.stderr", "w")
        self.p = subprocess.Popen([sys.executable, __file__, "--worker", str(path)],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=self.err, text=True)

    def send(self, do, **kw):
        self.p.stdin.write(json.dumps({"do": do, **kw}) + "\n")
        self.p.stdin.flush()

    def receive(self):
        for line in self.p.stdout:
            if line.startswith("RESULT "):
                return json.loads(line[7:])
        self.p.wait()
        self.err.close()
        tail = Path(self.err.name).read_text()[-3000:]
        raise RuntimeError(f"ctr-jax worker {self.name} exited ({self.p.returncode}):\n{tail}")

    def ask(self, do, **kw):
        self.send(do, **kw)
        return self.receive()

    def close(self):
        if self.p.poll() is None:
            self.send("quit")
            self.p.wait()
        self.err.close()


def together(workers, do, rows):
    """The same command to each worker at once, on its own rows file; their results
    and arrays."""
    for j, w in enumerate(workers):
        w.send(do, rows=str(rows[j]), arrays=str(w.work / f"{w.name}_{do}.npz"))
    res = [w.receive() for w in workers]
    arr = [dict(np.load(w.work / f"{w.name}_{do}.npz")) for w in workers]
    return res, arr


# --- comparison and report -----------------------------------------------------------


def tip_gap(a, a_ok, b, b_ok):
    """Max |a − b| over rows both converged on; how many differ by more than 1 mm; the
    max over the others (the same branch)."""
    both = a_ok & b_ok
    d = np.linalg.norm(a - b, axis=1)[both]
    same = d <= BRANCH_M
    return {"both_converged": int(both.sum()),
            "max_m": float(d.max()) if d.size else float("nan"),
            "another_branch": int((~same).sum()),
            "max_same_branch_m": float(d[same].max()) if same.any() else float("nan")}


def _least(rounds, keys):
    """Cases of the first round, each of `keys` the least over the rounds (and every
    round's value under `rounds`)."""
    out = [dict(c) for c in rounds[0]]
    for i, c in enumerate(out):
        c["rounds"] = {}
        for k in keys:
            vals = [r[i][k] for r in rounds]
            if all(v is not None for v in vals):
                c[k] = min(vals)
                c["rounds"][k] = vals
    return out


def _combine(rs):
    """Two halves timed together: the rate over all rows is rows / the slower half."""
    rows = sum(r["rows"] for r in rs)
    walls = [r["wall_s"] for r in rs]
    n_fail = sum(r["failures"] for r in rs)
    return {"solves_per_s": rows / max(walls), "wall_s": walls,
            "converged": 1.0 - n_fail / rows, "failures": n_fail}


def fmt(x, unit=""):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "—"
    if unit == "%":
        return f"{100 * x:.1f} %"
    if abs(x) >= 100:
        return f"{x:,.0f}"
    return f"{x:.3g}"


def print_table(R):
    pe, jx = R["peer"], R["ctr_jax"]
    print(f"\nrobot: {R['robot']}; {R['steps_per_segment']} RK4 steps per segment; "
          f"tip force {R['tip_force']} N; load average at start {R['load_average'][0]:.1f}")
    cols = ("peer 1 thr", "peer 2 thr", "peer 2 proc", "ctr-jax 1 core", "ctr-jax 2 proc",
            "jax/peer 1", "jax/peer 2")
    print(f"\n{'':30s}" + "".join(f"{c:>15s}" for c in cols))
    for key, label in (("cold", f"cold random ({R['samples']})"),
                       ("chain", f"warm chained ({R['chain']})")):
        p1, p2, pp = pe[key]["1_thread"], pe[key].get("2_threads"), pe[key].get("2_processes")
        j1, j2 = jx[key]["1_core"], jx[key].get("2_processes")
        r = R["ratios"][key]
        vals = [p1["solves_per_s"], p2 and p2["solves_per_s"], pp and pp["solves_per_s"],
                j1["solves_per_s"], j2 and j2["solves_per_s"], r["1"], r.get("2")]
        print(f"{label + ' solves/s':30s}" + "".join(f"{fmt(v):>15s}" for v in vals))
        vals = [p1["converged"], p2 and p2["converged"], pp and pp["converged"],
                j1["converged"], j2 and j2["converged"]]
        print(f"{'  converged':30s}" + "".join(f"{fmt(v, '%'):>15s}" for v in vals))
    print(f"\nnominal single solves, one core (median µs; ratio = peer / ctr-jax), "
          f"{R['reps']} repetitions; ctr-jax warm: jitted solve(dense=False); w+J: "
          f"{jx['solve_J_method']}; rt warm: realtime_solver(jacobians=False); J row0: "
          "dx/dq, relative difference")
    print(f"{'case':6s}" + "".join(f"{c:>12s}" for c in (
        "peer cold", "jax cold", "peer warm", "jax warm", "ratio", "peer w+J", "jax w+J",
        "ratio", "|Δtip| m", "J row0 rel", "jax rt warm")))
    for c in R["nominal"]:
        print(f"{c['name']:6s}" + "".join(f"{fmt(v):>12s}" for v in (
            c["peer_cold_us"], c["jax_cold_us"], c["peer_warm_us"], c["jax_warm_us"],
            c["warm_ratio"], c["peer_warm_J_us"], c["jax_warm_J_us"], c["warm_J_ratio"]))
              + f"{c['tip_diff_m']:>12.1e}{c['J_row0_rel_diff']:>12.1e}"
              + f"{fmt(c['jax_realtime_warm_no_J_us']):>12s}")
    a = R["agreement"]
    print(f"\ntip agreement (m; 'other branch': > {BRANCH_M * 1e3:g} mm apart)")
    for k, v in a.items():
        print(f"  {k:44s} max {v['max_m']:.2e} over {v['both_converged']} both converged; "
              f"other branch {v['another_branch']}; max on the same branch "
              f"{v['max_same_branch_m']:.2e}")
    f = R["peer_cold_failures"]
    print(f"\npeer cold failures: {f['count']} of {R['samples']} (rows {f['rows']}); ctr-jax "
          f"converged on {sum(f['ctr_jax_converged'])} of those listed"
          + (f" (solve_batch phases {f['ctr_jax_phase']})" if f["ctr_jax_phase"] else ""))
    fresh = "fresh cache" if R["compile_cache"]["fresh"] else "REUSED cache: cache loads"
    print(f"compile (s, {fresh}): "
          + json.dumps({k: round(v, 1) for k, v in R["compile_s"].items()}))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peer-dir", default=os.environ.get("CTR_PEER_DIR", "/work/peer-build"),
                    help="folder with the peer binaries (default: $CTR_PEER_DIR or "
                    "/work/peer-build)")
    ap.add_argument("--steps", type=int, default=4, help="RK4 steps per segment (both)")
    ap.add_argument("--samples", type=int, default=500, help="cold random configurations")
    ap.add_argument("--chain", type=int, default=500, help="configurations on the warm path")
    ap.add_argument("--path-step", type=float, nargs=2, default=(5e-3, 5e-5),
                    metavar=("RAD", "M"), help="largest α and β change per path step")
    ap.add_argument("--reps", type=int, default=100, help="repetitions per nominal case")
    ap.add_argument("--chunk", type=int, default=16,
                    help="ctr-jax vmap chunk (fallback; small: a vmapped Newton loop runs as "
                    "long as its slowest configuration)")
    ap.add_argument("--rounds", type=int, default=2,
                    help="timed rounds of the rate measurements (the best is kept; "
                    "one-core runs alternate the two cores)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--force", action="store_true",
                    help=f"a {TIP_FORCE[0]} N tip force along +x (base frame) on every "
                    "random configuration")
    ap.add_argument("--tip-force", type=float, nargs=3, default=None, metavar=("FX", "FY", "FZ"))
    ap.add_argument("--json", default=str(DEFAULT_JSON), help="where to write the results")
    ap.add_argument("--cache-dir", default=None,
                    help="persistent JAX compilation cache (default: a fresh temporary one)")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return _Server(json.loads(Path(args.worker).read_text())).serve()

    binary = Path(args.peer_dir) / f"peer_s{args.steps}_nofloor"
    if not (binary.is_file() and os.access(binary, os.X_OK)):
        print(f"SKIPPED: no peer binary {binary} (build it outside the repository with "
              f"/work/shared/peers/timclab-ctr/build.sh SRC OUT {args.steps}; "
              "--peer-dir or CTR_PEER_DIR names OUT)")
        return 0
    force = tuple(args.tip_force) if args.tip_force else (TIP_FORCE if args.force else (0, 0, 0))
    force = tuple(float(x) for x in force)
    cores = sorted(os.sched_getaffinity(0))
    two = len(cores) >= 2
    t_start = time.perf_counter()
    load_avg = os.getloadavg()

    import tomllib

    tubes = tomllib.loads(ROBOT.read_text())["tubes"]
    lengths = [t["straight_length"] + t["curved_length"] for t in tubes]
    cold_q = configurations(lengths, args.samples, args.seed)
    chain_q = chain_path(lengths, args.chain, args.seed + 1, *args.path_step)

    with tempfile.TemporaryDirectory(prefix="peer_ctr_") as tmp:
        work = Path(tmp)
        cache = args.cache_dir or str(work / "jax_cache")
        cache_reused = bool(args.cache_dir) and any(Path(args.cache_dir).glob("*"))
        files = {}
        for name, q in (("cold", cold_q), ("chain", chain_q)):
            np.save(work / f"{name}.npy", q)
            rows = np.concatenate([q, np.tile(force, (len(q), 1))], axis=1)
            np.savetxt(work / f"{name}.csv", rows, fmt="%.17g")
            files[name] = work / f"{name}.csv"

        # --- ctr-jax: two pinned processes compile at once, sharing a persistent
        # compilation cache (what one has compiled the other loads); nothing is timed
        # meanwhile
        base = {"robot": str(ROBOT), "steps": args.steps, "tip_force": force,
                "chunk": args.chunk, "cache_dir": cache, "warm_rows": str(work / "cold.npy")}
        say = lambda m: print(f"[{time.perf_counter() - t_start:5.0f} s] {m}", flush=True)  # noqa: E731
        say(f"peer: {binary}; ctr-jax: compiling in {len(cores[:2])} processes ...")
        A = Worker(dict(base, cores=cores[:1], compile=["batch", "step"] if two else
                        ["batch", "step", "solve_j", "reference"]), work, "jaxA")
        B = (Worker(dict(base, cores=cores[1:2],
                         compile=["reference", "solve_j", "batch", "step"]), work, "jaxB")
             if two else None)
        try:
            infos = {"A": A.receive()} | ({"B": B.receive()} if B else {})
            compile_s = {f"ctr-jax {k} (process {p})": v for p, i in infos.items()
                         for k, v in i["compile_s"].items()}
            info = infos["B" if B else "A"]
            jax_res = {"batch_method": info["batch_method"],
                       "solve_J_method": info["solve_J_method"], "cold": {}, "chain": {}}
            peer = {"binary": str(binary), "cold": {}, "chain": {}}
            rows = {}
            for key, q in (("cold", cold_q), ("chain", chain_q)):
                h = len(q) // 2
                np.save(work / f"{key}_0.npy", q[:h])
                np.save(work / f"{key}_1.npy", q[h:])
                rows[key] = (len(q), h)

            # --- timed, the peer and ctr-jax in turn (the worker processes wait on
            # stdin meanwhile), best of --rounds; one-core runs alternate the cores
            tabs, arrays = {}, {}

            def keep(store, mode, r):
                r["rounds"] = store.get(mode, {}).get("rounds", []) + [r["solves_per_s"]]
                if mode not in store or r["solves_per_s"] > store[mode]["solves_per_s"]:
                    store[mode] = r
                else:
                    store[mode]["rounds"] = r["rounds"]

            for rnd in range(args.rounds):
                say(f"round {rnd + 1}/{args.rounds} ...")
                # one core: the two cores in turn (their load from other work differs)
                c = rnd % len(cores[:2])
                for key in ("cold", "chain"):
                    n, h = rows[key]
                    r, tab, w = peer_file(binary, files[key], key, work,
                                          [(0, n, cores[c:c + 1])], 1, "1t")
                    r = peer_summary(r, tab, w) | {"core": cores[c]}
                    keep(peer[key], "1_thread", r)
                    tabs.setdefault(key, tab)
                    (r,), (arr,) = together([(A, B)[c]], key, [work / f"{key}.npy"])
                    r["core"] = cores[c]
                    keep(jax_res[key], "1_core", r)
                    arrays.setdefault(key, arr)
                    if two:
                        r, tab, w = peer_file(binary, files[key], key, work,
                                              [(0, h, cores[:1]), (h, n, cores[1:2])], 1, "2p")
                        keep(peer[key], "2_processes", peer_summary(r, tab, w))
                        res, _ = together([A, B], key, [work / f"{key}_0.npy",
                                                        work / f"{key}_1.npy"])
                        keep(jax_res[key], "2_processes", _combine(res))
                        if rnd == 0:  # OpenMP inside each solve: once is enough
                            r, tab, w = peer_file(binary, files[key], key, work,
                                                  [(0, n, cores[:2])], 2, "2t")
                            keep(peer[key], "2_threads", peer_summary(r, tab, w))
            for key in ("cold", "chain"):
                print(f"  {key} solves/s: peer " + json.dumps(
                    {k: round(v["solves_per_s"]) for k, v in peer[key].items()})
                      + ", ctr-jax " + json.dumps(
                    {k: round(v["solves_per_s"]) for k, v in jax_res[key].items()
                     if isinstance(v, dict)}), flush=True)
            # nominal cases, one core (B's when there are two), the peer and ctr-jax in
            # turn for --rounds rounds; per case and quantity the least median is kept
            say("nominal cases ...")
            p_rounds, j_rounds = [], []
            for _ in range(args.rounds):
                p_rounds.append(peer_nominal(binary, work, args.reps,
                                             cores[1:2] if two else cores[:1]))
                j_rounds.append((B or A).ask("nominal", reps=args.reps))
            peer["nominal"] = p_rounds[0]
            peer["nominal"]["cases"] = _least(
                [r["cases"] for r in p_rounds],
                ("cold_median_us", "warm_median_us", "warm_J_median_us"))
            jax_nominal = _least(j_rounds, ("cold_median_us", "warm_median_us",
                                            "warm_J_median_us",
                                            "realtime_warm_no_J_median_us"))

            # --- untimed: the reference
            say(f"reference ({REF_STEPS} steps per segment) ...")
            if two:
                t0 = time.perf_counter()
                A.ask("prepare", what="reference")  # from the cache B filled
                compile_s["ctr-jax reference (process A, from the cache)"] = (
                    time.perf_counter() - t0)
                res, ref = together([A, B], "reference", [work / "cold_0.npy",
                                                          work / "cold_1.npy"])
                ref_tip = np.concatenate([x["tip"] for x in ref])
                ref_ok = np.concatenate([x["ok"] for x in ref])
            else:
                res, (ref,) = together([A], "reference", [work / "cold.npy"])
                ref_tip, ref_ok = ref["tip"], ref["ok"]
            jax_res["reference_wall_s"] = max(x["wall_s"] for x in res)
        finally:
            for w in (A, B):
                if w:
                    w.close()

    # --- agreement
    p_cold, p_chain = tabs["cold"], tabs["chain"]
    pc_tip, pc_ok = p_cold[:, 3:6], p_cold[:, 1] >= 0
    pch_tip, pch_ok = p_chain[:, 3:6], p_chain[:, 1] >= 0
    jc_tip, jc_ok = arrays["cold"]["tip"], arrays["cold"]["ok"].astype(bool)
    jch_tip, jch_ok = arrays["chain"]["tip"], arrays["chain"]["ok"].astype(bool)
    ref_ok = ref_ok.astype(bool)
    agreement = {
        f"cold: peer vs ctr-jax ({args.steps} steps)": tip_gap(pc_tip, pc_ok, jc_tip, jc_ok),
        f"cold: peer vs reference ({REF_STEPS} steps)": tip_gap(pc_tip, pc_ok, ref_tip, ref_ok),
        f"cold: ctr-jax vs reference ({REF_STEPS} steps)": tip_gap(jc_tip, jc_ok, ref_tip,
                                                                   ref_ok),
        "warm chain: peer vs ctr-jax": tip_gap(pch_tip, pch_ok, jch_tip, jch_ok),
    }
    d = np.linalg.norm(pc_tip - ref_tip, axis=1)
    other = np.flatnonzero(pc_ok & ref_ok & (d > BRANCH_M))
    examples = [{"row": int(i), "q": cold_q[i].tolist(), "peer_tip": pc_tip[i].tolist(),
                 "reference_tip": ref_tip[i].tolist(), "ctr_jax_tip": jc_tip[i].tolist()}
                for i in other[:10]]
    peer_failed = np.flatnonzero(~pc_ok)
    nominal = []
    for pcase, jcase in zip(peer["nominal"]["cases"], jax_nominal):
        Jp, Jj = np.asarray(pcase["J_row0"]), np.asarray(jcase["J_row0"])
        nominal.append({
            "name": pcase["name"],
            "peer_cold_us": pcase["cold_median_us"], "jax_cold_us": jcase["cold_median_us"],
            "peer_warm_us": pcase["warm_median_us"], "jax_warm_us": jcase["warm_median_us"],
            "peer_warm_J_us": pcase["warm_J_median_us"],
            "jax_warm_J_us": jcase["warm_J_median_us"],
            "jax_realtime_warm_no_J_us": jcase["realtime_warm_no_J_median_us"],
            "cold_ratio": pcase["cold_median_us"] / jcase["cold_median_us"],
            "warm_ratio": pcase["warm_median_us"] / jcase["warm_median_us"],
            "warm_J_ratio": pcase["warm_J_median_us"] / jcase["warm_J_median_us"],
            "peer_iterations": {"cold": pcase["cold_iterations"], "warm": pcase["warm_iterations"]},
            "jax_iterations": {"cold": jcase["cold_iterations"], "warm": jcase["warm_iterations"]},
            "tip_diff_m": float(np.linalg.norm(np.asarray(pcase["tip"]) - jcase["tip"])),
            "J_row0_rel_diff": float(np.max(np.abs(Jp - Jj)) / np.max(np.abs(Jj))),
            "peer_J_row0": Jp.tolist(), "jax_J_row0": Jj.tolist()})
    ratios = {}
    for key in ("cold", "chain"):
        r = {"1": jax_res[key]["1_core"]["solves_per_s"]
             / peer[key]["1_thread"]["solves_per_s"]}
        if two:
            best_peer = max(peer[key]["2_threads"]["solves_per_s"],
                            peer[key]["2_processes"]["solves_per_s"])
            r["2"] = jax_res[key]["2_processes"]["solves_per_s"] / best_peer
        ratios[key] = r
    R = {
        "robot": str(ROBOT.relative_to(HERE.parent)), "steps_per_segment": args.steps,
        "reference_steps_per_segment": REF_STEPS, "tip_force": list(force),
        "samples": args.samples, "chain": args.chain, "path_step": list(args.path_step),
        "reps": args.reps, "seed": args.seed, "cores": len(cores),
        "load_average": list(load_avg), "load_average_end": list(os.getloadavg()),
        "peer": peer, "ctr_jax": jax_res,
        "ratios": ratios | {"note": "rates: ctr-jax / peer; '2': ctr-jax two processes / "
                            "the faster of the peer's two threads and two processes"},
        "nominal": nominal, "agreement": agreement,
        "peer_other_branch_examples": examples,
        "peer_cold_failures": {
            "count": int(peer_failed.size), "rows": peer_failed[:20].tolist(),
            "ctr_jax_converged": jc_ok[peer_failed[:20]].tolist(),
            "ctr_jax_phase": (arrays["cold"]["phase"][peer_failed[:20]].tolist()
                              if arrays["cold"]["phase"].size else None),
            "note": "solve_batch phase: 0 Newton from the cold guess, 1 from the nearest "
                    "converged neighbour, 2 continuation"},
        "compile_cache": {"dir": args.cache_dir or "(a fresh temporary folder)",
                          "fresh": not cache_reused},
        "compile_s": compile_s, "total_s": time.perf_counter() - t_start,
    }
    print_table(R)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(R, indent=1) + "\n")
    print(f"\nwritten {out} ({R['total_s']:.0f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
