"""Rod dynamics against PyElastica: a suddenly loaded steel cantilever, damping off.

    python benchmarks/dynamics.py [--duration 1.0] [--quick]
                                  [--json benchmarks/results/dynamics_pyelastica.json]

Scenario: a straight 0.5 m steel rod (2 mm diameter, E = 200 GPa, Poisson 0.3,
7800 kg/m³) along +z from the origin, clamped at the base, at rest; a constant tip
force of 0.01 N along +x from t = 0; no gravity, no damping. The tip oscillates about
the static deflection P L³/(3EI) = 2.65 mm at the first natural frequency (5.67 Hz,
Euler–Bernoulli).

- ctr_jax: `ctr_jax.dynamics.simulate` (Cosserat rod, BDF-α with α = −0.3, implicit
  steps solved by shooting, 40 RK4 steps along the rod), float64, Δt = 1.5 ms;
  refined run: Δt/2 and 80 steps along the rod.
- PyElastica: `CosseratRod.straight_rod` with `OneEndFixedBC` (first node and first
  element fixed), `EndpointForces` (ramp-up time Δt/2: full force from the first force
  evaluation, which PositionVerlet makes at mid-step), `PositionVerlet`, 50 elements,
  Δt = 0.3 µs; refined run: 100 elements at the same Δt. No damper is added (PyElastica
  has no internal damping unless one is). The explicit step is bounded by the
  shear/rotation oscillation of each element, ω² ≈ α_c G A/(ρ I) = α_c G/ρ · 16/d²,
  i.e. Δt < 2/ω ≈ 0.32 µs for this 2 mm rod whatever the grid (0.32 µs ran away within
  0.01 s at 50 elements, 0.31 µs did not); at that step the mode-1 phase error of the
  Verlet scheme, (ω₁Δt)², is ~1e-10, so the grid is refined and the step is not.
  PyElastica uses a Timoshenko shear factor α_c = 27/28, ctr_jax none: with
  EI/(GA L²) ~ 1e-5 the difference is below everything reported here. PyElastica's tip
  is recorded every 0.1 ms by a callback.

Measured, from the tip x(t) of each run: the first-mode frequency (spectral peak of
x − mean with a Hann window, 16× zero padding and a parabolic fit of the log magnitude
around the peak; zero crossings of x − mean as a check), against Euler–Bernoulli; the
mean deflection and the mode-1 amplitude (least-squares fit of m + a cos 2πft +
b sin 2πft at that frequency, over the whole run), the raw peak-to-peak swing (which
also holds the higher modes: PyElastica keeps them undamped, BDF-α damps them); the RMS
difference of two traces at the sample times of the coarser one (ctr_jax's steps; the
other trace linearly interpolated), relative to the mode-1 amplitude. Each code is
compared with its own refined run (its discretisation error), the two codes with each
other, and PyElastica's frequency, mean, amplitude and whole trace (2 x₁₀₀ − x₅₀) are
also Richardson-extrapolated in the grid (first order: its clamp acts as if the rod were
about half an element shorter, which shifts f₁ by ~+2 % and the mean by ~−3 % at 50
elements).

Wall times, for the same simulated time, all in one run of this script: ctr_jax's
first call (JIT compile) is reported apart and its warm calls (`block_until_ready`)
are timed before and after each PyElastica run, alternating (these 2-core machines
drift 2–3× over minutes); the speed ratio divides PyElastica's time by the mean of the
ctr_jax calls around it. PyElastica's numba kernels compile (or load from numba's
cache) on first use: a short first run of 2000 steps is timed apart, then the full
runs. Both codes run on one core in effect (ctr_jax's scan of small kernels is no
faster on two). The whole run takes 6–8 minutes (the two PyElastica runs, ~3 minutes
each); `--quick` is a smoke run of 0.05 s simulated time that writes its results to the
temporary directory.

Writes the JSON summary and a plot (`.png` beside it) of both tip traces and their
difference.
"""

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import ctr_jax as cj  # noqa: E402
from ctr_jax.dynamics import DynamicRod, min_time_step, simulate  # noqa: E402

HERE = Path(__file__).resolve().parent
LENGTH, DIAMETER, YOUNG, POISSON, DENSITY = 0.5, 2e-3, 200e9, 0.3, 7800.0
TIP_FORCE = 0.01  # N, along +x
ALPHA = -0.3
CJ_DT, CJ_STEPS = 1.5e-3, 40
PE_DT, PE_ELEMENTS = 3e-7, 50
PE_SAMPLE = 1e-4  # s between recorded PyElastica tip positions
PE_WARMUP_STEPS = 2000


def import_elastica():
    try:
        import elastica
    except ImportError:
        sys.exit("benchmarks/dynamics.py compares against PyElastica, which is not installed: "
                 "pip install pyelastica  (or: pip install -e '.[bench]')")
    return elastica


# --- the two simulations --------------------------------------------------------------

def ctr_jax_run(duration, dt, steps, repeat=1):
    """Simulate; returns (t, tip (K+1, 3), all converged, [wall times of each call])."""
    dyn = DynamicRod.from_material(LENGTH, DIAMETER, YOUNG, DENSITY, poisson_ratio=POISSON)
    load = cj.Load(tip_force=(TIP_FORCE, 0.0, 0.0))
    walls = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        tr = jax.block_until_ready(
            simulate(dyn, duration=duration, dt=dt, load=load, alpha=ALPHA, steps=steps))
        walls.append(time.perf_counter() - t0)
    return (np.asarray(tr.t), np.asarray(tr.tip_position), bool(np.all(tr.converged)), walls)


def pyelastica_run(ea, duration, dt, n_elem, num_steps=None):
    """Simulate; returns (t, tip (K+1, 3), wall time of the stepping loop)."""

    class Cantilever(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.CallBacks):
        pass

    class TipRecorder(ea.CallBackBaseClass):
        def __init__(self, step_skip, samples):
            super().__init__()
            self.step_skip = step_skip
            self.samples = samples

        def make_callback(self, system, time, current_step):
            if current_step % self.step_skip == 0:
                self.samples.append((float(time), *system.position_collection[:, -1]))

    sim = Cantilever()
    rod = ea.CosseratRod.straight_rod(
        n_elem, np.zeros(3), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]),
        LENGTH, 0.5 * DIAMETER, DENSITY, youngs_modulus=YOUNG,
        shear_modulus=YOUNG / (2.0 * (1.0 + POISSON)))
    sim.append(rod)
    sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,),
                             constrained_director_idx=(0,))
    sim.add_forcing_to(rod).using(ea.EndpointForces, np.zeros(3),
                                  np.array([TIP_FORCE, 0.0, 0.0]), ramp_up_time=0.5 * dt)
    samples = []
    sim.collect_diagnostics(rod).using(
        TipRecorder, step_skip=max(1, round(PE_SAMPLE / dt)), samples=samples)
    sim.finalize()  # records t = 0
    stepper = ea.PositionVerlet()
    num_steps = round(duration / dt) if num_steps is None else num_steps
    t, dt = np.float64(0.0), np.float64(dt)
    t0 = time.perf_counter()
    for _ in range(num_steps):
        t = stepper.step(sim, t, dt)
    wall = time.perf_counter() - t0
    data = np.asarray(samples)
    return data[:, 0], data[:, 1:], wall


# --- trace analysis -------------------------------------------------------------------

def spectral_frequency(t, x):
    """First-mode frequency: the peak of |FFT| of the Hann-windowed x − mean (16× zero
    padding), refined by a parabola through the log magnitudes around it."""
    x = x - x.mean()
    n = x.size
    if n < 8:
        return math.nan
    nfft = 16 * n
    mag = np.abs(np.fft.rfft(x * np.hanning(n), nfft))
    k = int(np.argmax(mag[1:-1])) + 1
    a, b, c = np.log(mag[k - 1:k + 2] + 1e-300)
    shift = 0.5 * (a - c) / (a - 2.0 * b + c)
    return float((k + shift) / (nfft * (t[1] - t[0])))


def crossing_frequency(t, x, mean):
    """Frequency from the upward and downward zero crossings of x − mean."""
    y = x - mean
    i = np.flatnonzero(np.sign(y[:-1]) * np.sign(y[1:]) < 0)
    if i.size < 3:
        return math.nan
    tc = t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])
    return float((tc.size - 1) / (2.0 * (tc[-1] - tc[0])))


def mode_fit(t, x, f):
    """Least-squares m + a cos 2πft + b sin 2πft: (mean m, amplitude √(a² + b²))."""
    if not math.isfinite(f):
        return float(np.mean(x)), 0.5 * float(np.ptp(x))
    w = 2.0 * math.pi * f * t
    coef, *_ = np.linalg.lstsq(np.stack([np.ones_like(t), np.cos(w), np.sin(w)], 1), x,
                               rcond=None)
    return float(coef[0]), float(math.hypot(coef[1], coef[2]))


def trace_stats(t, x):
    f = spectral_frequency(t, x)
    mean, amp = mode_fit(t, x, f)
    return {"frequency_hz": f, "frequency_crossings_hz": crossing_frequency(t, x, mean),
            "mean_m": mean, "mode1_amplitude_m": amp, "peak_to_peak_m": float(np.ptp(x))}


def rms_difference(t_eval, run_a, run_b, amplitude):
    """RMS of x_a − x_b at the times `t_eval` (each trace linearly interpolated, exact
    at its own times), relative to `amplitude`."""
    t_eval = t_eval[t_eval <= min(run_a[0][-1], run_b[0][-1]) + 1e-12]
    d = np.interp(t_eval, *run_a) - np.interp(t_eval, *run_b)
    return float(np.sqrt(np.mean(d * d)) / amplitude)


def rel(a, b):
    return float((a - b) / b)


def compare(sa, sb, run_a, run_b, t_eval):
    """Relative differences of run a from run b (RMS trace difference at `t_eval`, over
    b's mode-1 amplitude)."""
    return {"frequency": rel(sa["frequency_hz"], sb["frequency_hz"]),
            "mean": rel(sa["mean_m"], sb["mean_m"]),
            "mode1_amplitude": rel(sa["mode1_amplitude_m"], sb["mode1_amplitude_m"]),
            "peak_to_peak": rel(sa["peak_to_peak_m"], sb["peak_to_peak_m"]),
            "rms_trace_over_amplitude": rms_difference(t_eval, run_a, run_b,
                                                       sb["mode1_amplitude_m"])}


# --- output ---------------------------------------------------------------------------

def plot(runs, summary, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cj_run, pe_run, pe_fine = runs["ctr_jax"], runs["pyelastica"], runs["pyelastica_refined"]
    s_cj, s_pe = summary["ctr_jax"], summary["pyelastica"]
    fig, (ax, dx) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True,
                                 gridspec_kw={"height_ratios": [2, 1]})
    ax.plot(cj_run[0], cj_run[1] * 1e3, color="C0", lw=1.6,
            label=f"ctr_jax (BDF-α {ALPHA}, Δt = {s_cj['dt_s'] * 1e3:.4g} ms, "
                  f"{s_cj['num_steps']} steps, {s_cj['steps_along_rod']} along the rod; "
                  f"{s_cj['wall_s']:.2f} s warm)")
    ax.plot(pe_run[0], pe_run[1] * 1e3, color="C3", lw=0.9,
            label=f"PyElastica {summary['setup']['pyelastica_version']} (PositionVerlet, "
                  f"Δt = {s_pe['dt_s'] * 1e6:.3g} µs, {s_pe['num_steps']} steps, "
                  f"{s_pe['n_elem']} elements; {s_pe['wall_s']:.1f} s)")
    ax.plot(pe_fine[0], pe_fine[1] * 1e3, color="C1", lw=0.7, ls="--",
            label=f"PyElastica, {summary['pyelastica_refined']['n_elem']} elements "
                  f"({summary['pyelastica_refined']['wall_s']:.1f} s)")
    delta_mm = summary["setup"]["static_deflection_euler_bernoulli_m"] * 1e3
    ax.axhline(delta_mm, color="k", lw=0.7, ls=":", label="static deflection PL³/3EI")
    ax.set_ylabel("tip x (mm)")
    ax.set_title(f"Suddenly loaded cantilever, no damping: tip x(t); ctr_jax "
                 f"{summary['comparison']['speed_ratio']:.0f}× faster")
    ax.set_ylim(-0.2 * delta_mm, 2.75 * delta_mm)
    ax.legend(fontsize=8, loc="upper left")
    n1, n2 = s_pe["n_elem"], summary["pyelastica_refined"]["n_elem"]
    diffs = [(pe_run, f"PyElastica {n1} el. − ctr_jax", "C3"),
             (pe_fine, f"PyElastica {n2} el. − ctr_jax", "C1")]
    if "pyelastica_extrapolated" in runs:
        diffs.append((runs["pyelastica_extrapolated"],
                      f"PyElastica extrapolated (2 x_{n2} − x_{n1}) − ctr_jax", "C2"))
    for (t, x), label, color in diffs:
        dx.plot(cj_run[0], (np.interp(cj_run[0], t, x) - cj_run[1]) * 1e3, color=color,
                lw=0.9, label=label)
    dx.set_xlabel("t (s)")
    dx.set_ylabel("difference (mm)")
    dx.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def clean(obj):
    """NaN → None, for strict JSON."""
    if isinstance(obj, dict):
        return {k: clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def print_table(s):
    su, cmp_ = s["setup"], s["comparison"]
    print(f"\njax {jax.__version__} (float64, {jax.devices()[0].platform}), PyElastica "
          f"{su['pyelastica_version']}, {su['duration_s']:g} s simulated")
    print(f"Euler-Bernoulli: f1 = {su['f1_euler_bernoulli_hz']:.4f} Hz, static deflection "
          f"{su['static_deflection_euler_bernoulli_m'] * 1e3:.4f} mm")
    cols = ("ctr_jax", "ctr_jax_refined", "pyelastica", "pyelastica_refined")
    print(f"\n{'':28s}" + "".join(f"{c:>20s}" for c in cols))

    def row(label, fn):
        print(f"{label:28s}" + "".join(f"{fn(s[c]):>20s}" for c in cols))

    row("grid", lambda r: f"{r['steps_along_rod']} steps" if "steps_along_rod" in r
        else f"{r['n_elem']} elements")
    row("dt (s)", lambda r: f"{r['dt_s']:.3g}")
    row("time steps", lambda r: f"{r['num_steps']}")
    row("f1 spectral (Hz)", lambda r: f"{r['frequency_hz']:.4f}")
    row("f1 zero crossings (Hz)", lambda r: f"{r['frequency_crossings_hz']:.4f}")
    row("f1 vs Euler-Bernoulli", lambda r: f"{r['frequency_vs_euler_bernoulli']:+.3%}")
    row("mean tip x (mm)", lambda r: f"{r['mean_m'] * 1e3:.4f}")
    row("mode-1 amplitude (mm)", lambda r: f"{r['mode1_amplitude_m'] * 1e3:.4f}")
    row("peak-to-peak (mm)", lambda r: f"{r['peak_to_peak_m'] * 1e3:.4f}")
    row("wall (s)", lambda r: f"{r['wall_s']:.3f}")
    row("first call (s)", lambda r: f"{r['first_call_s']:.2f}"
        if math.isfinite(r["first_call_s"]) else "-")
    row("us per time step", lambda r: f"{r['wall_s'] / r['num_steps'] * 1e6:.1f}")
    row("vs own refined: f1", lambda r: f"{r['vs_refined']['frequency']:+.3%}"
        if "vs_refined" in r else "-")
    row("  mean", lambda r: f"{r['vs_refined']['mean']:+.3%}" if "vs_refined" in r else "-")
    row("  mode-1 amplitude", lambda r: f"{r['vs_refined']['mode1_amplitude']:+.3%}"
        if "vs_refined" in r else "-")
    row("  RMS trace / amplitude", lambda r: f"{r['vs_refined']['rms_trace_over_amplitude']:.3%}"
        if "vs_refined" in r else "-")
    ex = cmp_["pyelastica_extrapolated"]
    print(f"\nPyElastica extrapolated in the grid (first order): f1 = {ex['frequency_hz']:.4f} "
          f"Hz ({ex['frequency_vs_euler_bernoulli']:+.3%} vs Euler-Bernoulli), mean "
          f"{ex['mean_m'] * 1e3:.4f} mm, mode-1 amplitude {ex['mode1_amplitude_m'] * 1e3:.4f} mm")
    if "rms_trace_vs_ctr_jax_refined_over_amplitude" in ex:
        print(f"  its trace (2 x_{2 * PE_ELEMENTS} - x_{PE_ELEMENTS}) vs ctr_jax refined: RMS "
              f"{ex['rms_trace_vs_ctr_jax_refined_over_amplitude']:.2%} of the amplitude")
    for key, label in (("base", "PyElastica vs ctr_jax"),
                       ("refined", "PyElastica refined vs ctr_jax refined")):
        c = cmp_[key]
        print(f"{label:40s} f1 {c['frequency']:+.3%}, mean {c['mean']:+.3%}, mode-1 amplitude "
              f"{c['mode1_amplitude']:+.3%}, peak-to-peak {c['peak_to_peak']:+.3%}, RMS "
              f"trace difference {c['rms_trace_over_amplitude']:.2%} of the amplitude")
    print(f"ctr_jax compile: {s['ctr_jax']['compile_s']:.1f} s (refined "
          f"{s['ctr_jax_refined']['compile_s']:.1f} s); ctr_jax warm calls "
          f"{', '.join(f'{w:.3f}' for w in s['ctr_jax']['warm_calls_s'])} s; "
          f"PyElastica first {PE_WARMUP_STEPS} steps {s['pyelastica']['first_call_s']:.2f} s")
    print(f"speed ratio PyElastica / ctr_jax (same simulated time): "
          f"{cmp_['speed_ratio']:.0f}x ({s['pyelastica']['n_elem']} elements), "
          f"{cmp_['speed_ratio_refined_pyelastica']:.0f}x "
          f"({s['pyelastica_refined']['n_elem']} elements)")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=None,
                   help="simulated time, s (default 1.0; 0.05 with --quick)")
    p.add_argument("--quick", action="store_true",
                   help="short smoke run; results go to the temporary directory")
    p.add_argument("--json", default=None,
                   help="output (default benchmarks/results/dynamics_pyelastica.json)")
    args = p.parse_args()
    ea = import_elastica()
    duration = args.duration if args.duration is not None else (0.05 if args.quick else 1.0)
    if args.json is None:
        folder = Path(tempfile.gettempdir()) if args.quick else HERE / "results"
        args.json = str(folder / "dynamics_pyelastica.json")

    dyn = DynamicRod.from_material(LENGTH, DIAMETER, YOUNG, DENSITY, poisson_ratio=POISSON)
    f1 = dyn.natural_frequencies(1)[0]
    EI = float(dyn.rod.bending_torsion_stiffness[0])
    delta = TIP_FORCE * LENGTH**3 / (3.0 * EI)
    # Steps that fit the duration exactly.
    cj_dt = duration / max(1, round(duration / CJ_DT))
    pe_dt = duration / max(1, round(duration / PE_DT))
    fine_dt = 0.5 * cj_dt
    assert fine_dt >= min_time_step(dyn, ALPHA), "refined ctr_jax step below min_time_step"

    log = lambda msg: print(msg, flush=True)
    # ctr_jax: first calls (compile), one warm call each.
    t_cj, tip_cj, conv_cj, walls_cj = ctr_jax_run(duration, cj_dt, CJ_STEPS, repeat=2)
    log(f"ctr_jax dt {cj_dt:g}: first call {walls_cj[0]:.1f} s, warm {walls_cj[1]:.3f} s")
    t_cf, tip_cf, conv_cf, walls_cf = ctr_jax_run(duration, fine_dt, 2 * CJ_STEPS, repeat=2)
    log(f"ctr_jax dt {fine_dt:g}: first call {walls_cf[0]:.1f} s, warm {walls_cf[1]:.3f} s")
    # PyElastica: a short first run (numba), then the full runs, ctr_jax timed between.
    _, _, pe_first = pyelastica_run(ea, duration, pe_dt, PE_ELEMENTS, num_steps=PE_WARMUP_STEPS)
    log(f"PyElastica first {PE_WARMUP_STEPS} steps: {pe_first:.2f} s")
    t_pe, tip_pe, wall_pe = pyelastica_run(ea, duration, pe_dt, PE_ELEMENTS)
    log(f"PyElastica {PE_ELEMENTS} elements: {wall_pe:.1f} s")
    walls_cj += ctr_jax_run(duration, cj_dt, CJ_STEPS)[3]
    t_pf, tip_pf, wall_pf = pyelastica_run(ea, duration, pe_dt, 2 * PE_ELEMENTS)
    log(f"PyElastica {2 * PE_ELEMENTS} elements: {wall_pf:.1f} s")
    walls_cj += ctr_jax_run(duration, cj_dt, CJ_STEPS)[3]

    warm_cj, warm_cf = walls_cj[1:], walls_cf[1:]
    runs = {"ctr_jax": (t_cj, tip_cj[:, 0]), "ctr_jax_refined": (t_cf, tip_cf[:, 0]),
            "pyelastica": (t_pe, tip_pe[:, 0]), "pyelastica_refined": (t_pf, tip_pf[:, 0])}
    # PyElastica's trace extrapolated in the grid, point by point (first order in 1/n).
    if t_pf.shape == t_pe.shape and np.allclose(t_pf, t_pe):
        runs["pyelastica_extrapolated"] = (t_pe, 2.0 * tip_pf[:, 0] - tip_pe[:, 0])
    stats = {k: trace_stats(*v) for k, v in runs.items()}
    for v in stats.values():
        v["frequency_vs_euler_bernoulli"] = rel(v["frequency_hz"], f1)
    n_cj, n_pe = len(t_cj) - 1, round(duration / pe_dt)
    s = {
        "setup": {
            "length_m": LENGTH, "diameter_m": DIAMETER, "youngs_modulus_pa": YOUNG,
            "poisson_ratio": POISSON, "density_kg_m3": DENSITY, "tip_force_n": TIP_FORCE,
            "duration_s": duration, "f1_euler_bernoulli_hz": f1,
            "static_deflection_euler_bernoulli_m": delta,
            "pyelastica_version": _version(),
            "jax_version": jax.__version__, "numpy_version": np.__version__,
        },
        "ctr_jax": {**stats["ctr_jax"], "dt_s": cj_dt, "alpha": ALPHA,
                    "steps_along_rod": CJ_STEPS, "num_steps": n_cj, "converged": conv_cj,
                    "first_call_s": walls_cj[0], "compile_s": walls_cj[0] - min(warm_cj),
                    "warm_calls_s": warm_cj, "wall_s": float(np.mean(warm_cj[:2]))},
        "ctr_jax_refined": {**stats["ctr_jax_refined"], "dt_s": fine_dt, "alpha": ALPHA,
                            "steps_along_rod": 2 * CJ_STEPS, "num_steps": len(t_cf) - 1,
                            "converged": conv_cf, "first_call_s": walls_cf[0],
                            "compile_s": walls_cf[0] - min(warm_cf),
                            "warm_calls_s": warm_cf, "wall_s": float(np.mean(warm_cf))},
        "pyelastica": {**stats["pyelastica"], "dt_s": pe_dt, "n_elem": PE_ELEMENTS,
                       "num_steps": n_pe, "first_call_s": pe_first,
                       "first_call_steps": PE_WARMUP_STEPS, "wall_s": wall_pe},
        "pyelastica_refined": {**stats["pyelastica_refined"], "dt_s": pe_dt,
                               "n_elem": 2 * PE_ELEMENTS, "num_steps": n_pe,
                               "first_call_s": math.nan, "wall_s": wall_pf},
    }
    s["ctr_jax"]["vs_refined"] = compare(stats["ctr_jax"], stats["ctr_jax_refined"],
                                         runs["ctr_jax"], runs["ctr_jax_refined"], t_cj)
    s["pyelastica"]["vs_refined"] = compare(stats["pyelastica"], stats["pyelastica_refined"],
                                            runs["pyelastica"], runs["pyelastica_refined"],
                                            t_pe)
    # First-order Richardson extrapolation of PyElastica in the element count.
    ext = {k: 2.0 * stats["pyelastica_refined"][k] - stats["pyelastica"][k]
           for k in ("frequency_hz", "mean_m", "mode1_amplitude_m")}
    ext["frequency_vs_euler_bernoulli"] = rel(ext["frequency_hz"], f1)
    ext["mean_vs_static_euler_bernoulli"] = rel(ext["mean_m"], delta)
    if "pyelastica_extrapolated" in runs:
        for key in ("ctr_jax", "ctr_jax_refined"):
            ext[f"rms_trace_vs_{key}_over_amplitude"] = rms_difference(
                runs[key][0], runs["pyelastica_extrapolated"], runs[key],
                stats[key]["mode1_amplitude_m"])
    s["comparison"] = {
        "base": compare(stats["pyelastica"], stats["ctr_jax"], runs["pyelastica"],
                        runs["ctr_jax"], t_cj),
        "refined": compare(stats["pyelastica_refined"], stats["ctr_jax_refined"],
                           runs["pyelastica_refined"], runs["ctr_jax_refined"], t_cf),
        "pyelastica_extrapolated": ext,
        "speed_ratio": wall_pe / float(np.mean(walls_cj[1:3])),
        "speed_ratio_refined_pyelastica": wall_pf / float(np.mean(walls_cj[2:4])),
    }
    s["comparison"]["notes"] = (
        "base/refined: relative differences of PyElastica from ctr_jax (RMS of the tip x "
        "difference on ctr_jax's step times over ctr_jax's mode-1 amplitude); vs_refined: "
        "of a run from the same code's refined run; speed ratios: PyElastica's wall time "
        "over the mean of the warm ctr_jax calls timed around it")
    print_table(s)

    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(clean(s), indent=2) + "\n")
    plot(runs, s, out.with_suffix(".png"))
    print(f"\nwrote {out} and {out.with_suffix('.png')}")


def _version():
    from importlib.metadata import version

    return version("pyelastica")


if __name__ == "__main__":
    sys.exit(main())
