"""`make bench`: speed and memory of the co-simulation, as ratios against baselines measured in
the same run (absolute numbers depend on the machine, the ratios much less).

1. Wall time per simulated second, Case II, each controller, step 1 ms and 0.1 ms, through the
   orchestrator (results.csv written), and the monolithic pure-Python loop with the same
   discretisation (reference.monolithic) at 1 ms. Target: co-simulation <= 2x monolithic.
2. The master's own overhead per FMU step: the same five FMUs driven by the MasterAlgorithm
   (no recording) against a hand-written loop of raw ctypes calls (preallocated buffers, one
   fmi2SetReal / fmi2DoStep / fmi2GetReal per FMU per step, value references resolved once).
   Target: <= 3 us per FMU step above the raw loop.
3. Peak resident memory of a 600 s run at 1 ms (a child process). Target: < 200 MB.

Every timing is the best of REPEATS runs (the master overhead, a small difference of two large
times: of 7), the runs of the quantities a ratio compares taken in turn, so that a passing load
on the machine shifts neither side alone. Measured on this machine: single runs of the overhead
scatter between 2.5 and 7.4 us.

Writes bench.md and bench.json into --out and prints the table.
"""
from __future__ import annotations

import argparse
import ctypes
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from orchestrator import jsonio

CONTROLLERS = ("ndob", "occ", "dc", "mssmc")
REPEATS = 3


def best_of(measures: dict, repeats: int = REPEATS) -> dict:
    """{label: the least of `repeats` values of measure()}, the measures called in turn."""
    values = {label: [] for label in measures}
    for _ in range(repeats):
        for label, measure in measures.items():
            values[label].append(measure())
    return {label: min(v) for label, v in values.items()}


def cosim_seconds_per_sim_second(controller: str, step: float, t_end: float) -> float:
    from orchestrator.run import run_system
    from studies.system import configure
    system = configure(case=2, controller=controller, step=step, t_end=t_end)
    with tempfile.TemporaryDirectory() as out:
        started = time.perf_counter()
        run_system(system, Path(out), progress=False, plot=False)
        return (time.perf_counter() - started) / t_end


def monolithic_seconds_per_sim_second(controller: str, step: float, t_end: float) -> float:
    from studies.system import configure
    from reference import models, monolithic
    system = configure(case=2, controller=controller, step=step, t_end=t_end)
    teleop = models.teleop(system)
    started = time.perf_counter()
    monolithic.simulate(teleop, step, system.n_steps)
    return (time.perf_counter() - started) / t_end


def _master_loop(system, steps: int):
    from orchestrator.run import build_master
    master, _ = build_master(system)
    master.initialize(system.stop_time)
    started = time.perf_counter()
    master.run(steps)
    elapsed = time.perf_counter() - started
    final = master.history[master.k % master.depth].copy()
    master.close()
    return elapsed, final


def _raw_loop(system, steps: int):
    """The same exchange written out by hand: Gauss-Seidel in the system's order, no delays,
    raw ctypes calls on preallocated buffers."""
    from orchestrator.run import build_master
    master, _ = build_master(system)
    master.initialize(system.stop_time)
    y = master.history[0].copy()
    plans = []
    for plan in master.plans:
        comp = plan.comp
        real_in, real_out = comp._in["Real"], comp._out["Real"]   # every variable here is a Real
        # set and get without ctypes' argument conversion, as the master calls them
        bare = [ctypes.CFUNCTYPE(ctypes.c_int)(ctypes.cast(f, ctypes.c_void_p).value)
                for f in (comp._dll.fmi2SetReal, comp._dll.fmi2GetReal)]
        plans.append((bare[0], comp._dll.fmi2DoStep, bare[1], comp._c, ctypes.c_void_p(comp._c),
                      real_in.refs, ctypes.c_size_t(real_in.n), real_in.buffer, real_out.refs,
                      ctypes.c_size_t(real_out.n), real_out.buffer, list(enumerate(plan.src.tolist())), plan.start,
                      real_out.n))
    h, t0 = system.step, system.start_time
    started = time.perf_counter()
    for k in range(steps):
        t = t0 + k * h
        for set_real, do_step, get_real, c, bare_c, vr_in, n_in, buf_in, vr_out, n_out, buf_out, src, start, width \
                in plans:
            for i, j in src:
                buf_in[i] = y[j]
            set_real(bare_c, vr_in, n_in, buf_in)
            do_step(c, t, h, 1)
            get_real(bare_c, vr_out, n_out, buf_out)
            y[start:start + width] = buf_out
    elapsed = time.perf_counter() - started
    master.close()
    return elapsed, y


def master_overhead_us(controller: str, steps: int, repeats: int = 7) -> dict:
    """(master loop - raw ctypes loop) per FMU step, same FMUs, same exchange, no recording;
    best of `repeats` for each, alternating, to keep other load on the machine out."""
    from studies.system import configure
    system = configure(case=2, controller=controller, step=1e-3, t_end=steps * 1e-3)
    finals = {}

    def timed(label, loop):
        def measure():
            elapsed, finals[label] = loop(system, steps)
            return elapsed
        return measure

    best = best_of({"master": timed("master", _master_loop), "raw": timed("raw", _raw_loop)}, repeats)
    final_master, final_raw = finals["master"], finals["raw"]
    agree = bool(abs(final_master - final_raw).max() <= 1e-12 * max(1.0, abs(final_raw).max()))
    n_calls = steps * len(system.components)
    return {"master_s": best["master"], "raw_s": best["raw"], "fmu_steps": n_calls,
            "overhead_us_per_fmu_step": (best["master"] - best["raw"]) / n_calls * 1e6, "same_result": agree}


def sweep_throughput(n_points: int = 8) -> dict:
    """Points per minute of a small sweep with 1 worker and with all cores (same points)."""
    import os
    from studies.sweep import grid, run_sweep
    points = grid(case=(1,), controller=("ndob", "occ", "dc", "mssmc"), delay=tuple(i * 1e-3 for i in range(n_points // 4)))
    result = {"points": len(points), "cores": os.cpu_count()}
    for label, workers in (("1 worker", 1), ("all cores", os.cpu_count())):
        with tempfile.TemporaryDirectory() as out:
            started = time.perf_counter()
            run_sweep(points, Path(out), workers=workers, progress=False)
            result[label] = len(points) / (time.perf_counter() - started) * 60.0
    result["speed_up"] = result["all cores"] / result["1 worker"]
    return result


def channel_cost(t_end: float = 5.0) -> dict:
    """Wall time per simulated second of Case II with pd-damping (two sites, all links of the
    channel busy) at 100 ms: constant delay (the baseline), a random network model on the
    master's connections, and the same model in Channel FMUs; ratios to the baseline (each the
    best of REPEATS)."""
    from orchestrator.run import run_system
    from studies.system import configure
    random = ("jitter=0.01", 'loss_model="gilbert-elliott"', "ge_p_gb=0.01", "ge_p_bg=0.19", "seed=1")
    variants = {"constant delay": dict(), "network model (connections)": dict(channel=random),
                "network model (Channel FMUs)": dict(channel=random, channel_fmus=True)}

    def measure(extra):
        system = configure(case=2, controller="pd-damping", delay=0.1, t_end=t_end, **extra)
        with tempfile.TemporaryDirectory() as folder:
            started = time.perf_counter()
            run_system(system, Path(folder), progress=False, plot=False)
            return (time.perf_counter() - started) / t_end

    out = best_of({label: (lambda extra=extra: measure(extra)) for label, extra in variants.items()})
    base = out["constant delay"]
    return {label: {"s_per_s": v, "ratio": v / base} for label, v in out.items()}


def frontier_throughput() -> dict:
    """Points per minute of a small frontier (Case II, the three delay-robust laws, 0 and 100 ms,
    plain and excited), 1 worker against all cores."""
    import os
    from studies.frontier import points
    from studies.sweep import run_sweep
    grid = points(cases=(2,), controllers=("wave", "tdpa", "pd-damping"), delays=(0.0, 0.1), random=False)
    result = {"points": len(grid), "cores": os.cpu_count()}
    for label, workers in (("1 worker", 1), ("all cores", os.cpu_count())):
        with tempfile.TemporaryDirectory() as out:
            started = time.perf_counter()
            run_sweep(grid, Path(out), workers=workers, progress=False)
            result[label] = len(grid) / (time.perf_counter() - started) * 60.0
    result["speed_up"] = result["all cores"] / result["1 worker"]
    return result


def boundary_methods(controllers=CONTROLLERS) -> dict:
    """The whole boundary table (both cases, the paper's laws, the four kinds at 1 ms) by each
    method, from an empty cache: wall time and evaluations (co-simulations or linearisations)."""
    from studies.boundaries import KINDS, find_all
    out = {}
    for method in ("simulation", "linear"):
        with tempfile.TemporaryDirectory() as folder:
            started = time.perf_counter()
            found = find_all((1, 2), controllers, Path(folder), 1e-3, 0.05, KINDS, None, None, method)
            out[method] = {"wall_s": time.perf_counter() - started, "boundaries": len(found),
                           "evaluations": sum(b.evaluations for b in found)}
    return out


def peak_memory_mb(t_end: float) -> float:
    """Peak resident memory of a child process running Case II for t_end. Read from VmHWM, the
    peak of the child's own address space: Linux carries a process's ru_maxrss over fork and
    exec, so the child's would include this process's size (measured: 86-159 MB inside
    `make bench` against 46 MB from a small parent)."""
    code = ("import tempfile, pathlib\n"
            "from orchestrator.run import run_system\n"
            "from studies.system import configure\n"
            f"s = configure(case=2, controller='ndob', step=1e-3, t_end={t_end})\n"
            "with tempfile.TemporaryDirectory() as d:\n"
            "    run_system(s, pathlib.Path(d), progress=False, plot=False)\n"
            "print(next(l for l in open('/proc/self/status') if l.startswith('VmHWM:')).split()[1])\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(proc.stdout.split()[-1]) / 1024.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/bench")
    p.add_argument("--t-end", type=float, default=5.0, help="simulated seconds per timing run")
    p.add_argument("--long", type=float, default=600.0, help="simulated seconds of the memory run")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, report = [], {"machine": {"python": sys.version.split()[0]}}
    for controller in CONTROLLERS:
        best = best_of({"mono": lambda: monolithic_seconds_per_sim_second(controller, 1e-3, args.t_end),
                        "co1": lambda: cosim_seconds_per_sim_second(controller, 1e-3, args.t_end),
                        "co01": lambda: cosim_seconds_per_sim_second(controller, 1e-4, args.t_end / 5)})
        mono, co1, co01 = best["mono"], best["co1"], best["co01"]
        rows.append({"controller": controller, "cosim_1ms_s_per_s": co1, "cosim_0.1ms_s_per_s": co01,
                     "monolithic_1ms_s_per_s": mono, "ratio_1ms": co1 / mono})
        print(f"{controller}: co-sim 1 ms {co1:.3f} s/s, 0.1 ms {co01:.3f} s/s, monolithic {mono:.3f} s/s, "
              f"ratio {co1 / mono:.2f}", flush=True)
    overhead = master_overhead_us("ndob", 5000)
    memory = peak_memory_mb(args.long)
    sweep = sweep_throughput()
    channel = channel_cost(args.t_end)
    frontier = frontier_throughput()
    methods = boundary_methods()
    report.update(timings=rows, master_overhead=overhead, peak_rss_mb_600s=memory, sweep=sweep, channel=channel,
                  frontier=frontier, boundary_methods=methods,
                  targets={"ratio_1ms": 2.0, "overhead_us_per_fmu_step": 3.0, "peak_rss_mb_600s": 200.0})
    lines = ["# Benchmark (Case II, wall seconds per simulated second)", "",
             "| controller | co-sim 1 ms | co-sim 0.1 ms | monolithic 1 ms | ratio 1 ms (target <= 2) |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['controller']} | {r['cosim_1ms_s_per_s']:.3f} | {r['cosim_0.1ms_s_per_s']:.3f} | "
              f"{r['monolithic_1ms_s_per_s']:.3f} | {r['ratio_1ms']:.2f} |" for r in rows]
    lines += ["", f"Master overhead above raw ctypes calls: {overhead['overhead_us_per_fmu_step']:.2f} us per FMU step "
              f"(target <= 3; master {overhead['master_s']:.3f} s vs raw {overhead['raw_s']:.3f} s for "
              f"{overhead['fmu_steps']} FMU steps; same result: {overhead['same_result']})",
              f"Peak RSS of a {args.long:g} s run at 1 ms: {memory:.0f} MB (target < 200)",
              f"Sweep throughput ({sweep['points']} points, Case I, 8 s each): {sweep['1 worker']:.1f} points/min "
              f"with 1 worker, {sweep['all cores']:.1f} with {sweep['cores']} cores: speed-up {sweep['speed_up']:.2f}",
              f"Frontier throughput ({frontier['points']} points: Case II, wave/tdpa/pd-damping, 0 and 100 ms, plain "
              f"and excited): {frontier['1 worker']:.1f} points/min with 1 worker, {frontier['all cores']:.1f} with "
              f"{frontier['cores']} cores: speed-up {frontier['speed_up']:.2f}",
              "", "Cost of the channel models (Case II, pd-damping, 100 ms, wall s per simulated s, ratio to the "
              "constant delay):", "", "| channel | s/s | ratio |", "|---|---|---|"]
    lines += [f"| {label} | {v['s_per_s']:.3f} | {v['ratio']:.2f} |" for label, v in channel.items()]
    lines += ["", "The whole boundary table (2 cases x 4 laws x 4 kinds, 1 ms resolution, empty cache):", "",
              "| method | wall [s] | boundaries | evaluations |", "|---|---|---|---|"]
    lines += [f"| {m} | {v['wall_s']:.0f} | {v['boundaries']} | {v['evaluations']} |" for m, v in methods.items()]
    (out / "bench.md").write_text("\n".join(lines) + "\n")
    jsonio.write(out / "bench.json", report)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
