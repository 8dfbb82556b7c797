"""What XLA's CPU code reaches on the batch-last kernels' kind of loop: the floor under
`benchmarks/kernels.py`.

    python benchmarks/xla_floor.py [--json benchmarks/results/xla_floor.json]

The loop: K = 28 rows of shape (B,) (a state of the concentric-tube models' size, batch
last), each step r_i ← r_i + 0.001 (r_{i+1} r_{i+2} − r_{i+3}) (4 flops per row and
element, no shared intermediates), 1,000 steps in a `lax.scan`. Timed, each in its own
process (XLA options are per process), pinned to one core unless stated:

- `kernels`: XLA's default (every fusion of the loop body a kernel of its own);
- `one_function`: the body compiled as one function
  (`xla_cpu_small_while_loop_byte_threshold`, what ctr-jax sets on import);
- `stacked`: the same with the state as one (K, B) array (`jnp.stack` of the rows);
- `two_devices_spmd`: two CPU devices in one process
  (`--xla_force_host_platform_device_count=2`), the batch split by `shard_map`, both
  cores, 2 × B elements, one function;
- `two_processes`: two one-device processes at once, one per core, timing from the
  same instant.

Reports ns per element and step, GFLOP/s, and the two-core speed-ups. What it showed:
XLA compiles each output row into its own vectorised loop (`<4 x double>`) that loads
its operands from memory and stores its result, so a row update costs ~2 cycles per
4-wide vector whatever the arithmetic: the loads, stores and loop overhead bound it,
not the flops.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
K, STEPS = 28, 1000
ONE_FUNCTION = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=4194304"


def worker(batch, layout, devices):
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    jax.config.update("jax_enable_x64", True)

    def update(rows):
        return [rows[i] + 0.001 * (rows[(i + 1) % K] * rows[(i + 2) % K] - rows[(i + 3) % K])
                for i in range(K)]

    if layout == "rows":
        def step(r, _):
            return tuple(update(list(r))), None
    else:
        def step(r, _):
            return jnp.stack(update([r[i] for i in range(K)])), None

    def run(r):
        return jax.lax.scan(step, r, None, length=STEPS)[0]

    n = batch * devices
    base = jnp.linspace(0.1, 0.2, n)
    if layout == "rows":
        state, fn = tuple(base + i for i in range(K)), jax.jit(run)
    else:
        state = jnp.stack([base + i for i in range(K)])
        fn = jax.jit(run)
        if devices > 1:
            mesh = Mesh(np.array(jax.devices()[:devices]), ("b",))
            spec = PartitionSpec(None, "b")
            fn = jax.jit(jax.shard_map(run, mesh=mesh, in_specs=spec, out_specs=spec))
            state = jax.device_put(state, NamedSharding(mesh, spec))
    jax.block_until_ready(fn(state))
    start = float(os.environ.get("XLA_FLOOR_START", "0"))  # a shared start (pairs)
    time.sleep(max(0.0, start - time.time()))
    times, t_end = [], time.perf_counter() + 1.0
    while len(times) < 7 or time.perf_counter() < t_end:
        t0 = time.perf_counter()
        jax.block_until_ready(fn(state))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _run(batch, layout, devices=1, flags="", cpu=None, start=0.0):
    env = dict(os.environ, XLA_FLAGS=flags, CTR_JAX_NO_XLA_TUNING="1",
               XLA_FLOOR_START=str(start))
    if devices > 1:
        env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={devices}"
    cmd = [sys.executable, __file__, "--worker", str(batch), layout, str(devices)]
    if cpu is not None:
        cmd = ["taskset", "-c", str(cpu)] + cmd
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True)


def _seconds(proc):
    out, _ = proc.communicate()
    if proc.returncode:
        raise RuntimeError("worker failed")
    return float(out.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, default=HERE / "results" / "xla_floor.json")
    parser.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        batch, layout, devices = args.worker
        print(worker(int(batch), layout, int(devices)))
        return

    def report(seconds, elements):
        return {"ns_per_element_step": seconds / (STEPS * elements) * 1e9,
                "gflops": 4 * K * STEPS * elements / seconds / 1e9}

    results = {}
    for batch in (128, 512):
        row = {
            "kernels": report(_seconds(_run(batch, "rows", cpu=1)), batch),
            "one_function": report(_seconds(_run(batch, "rows", flags=ONE_FUNCTION, cpu=1)),
                                   batch),
            "stacked": report(_seconds(_run(batch, "stacked", flags=ONE_FUNCTION, cpu=1)),
                              batch),
        }
        spmd = _seconds(_run(batch, "stacked", devices=2, flags=ONE_FUNCTION))
        row["two_devices_spmd"] = report(spmd, 2 * batch)
        start = time.time() + 15.0  # both compiled by then: the timed loops overlap
        pair = [_run(batch, "stacked", flags=ONE_FUNCTION, cpu=c, start=start)
                for c in (0, 1)]
        both = [_seconds(p) for p in pair]
        row["two_processes"] = report(max(both), 2 * batch)
        one = row["stacked"]["gflops"]
        row["speedup_two_devices_spmd"] = row["two_devices_spmd"]["gflops"] / one
        row["speedup_two_processes"] = row["two_processes"]["gflops"] / one
        results[str(batch)] = row
        print(f"B = {batch}:")
        for name, value in row.items():
            if isinstance(value, dict):
                print(f"  {name:18s} {value['ns_per_element_step']:7.1f} ns/element/step "
                      f"{value['gflops']:5.2f} GFLOP/s")
            else:
                print(f"  {name:18s} {value:.2f}x")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
