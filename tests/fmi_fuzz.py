"""A call-sequence fuzzer for FMUs, driven through fmpy's low-level FMU2Slave / FMU3Slave.

    python fmi_fuzz.py FMU [FMU ...] [--sequences N] [--seed S] [--timeout SECONDS] [--json FILE]

Each sequence runs in a child process forked from one that has the FMU instantiated, so that a
crash or a hang ends that child only: random FMI calls (life cycle in any order, doStep with
odd times and steps, setters on any Real with odd values, on the Integers, Booleans and Strings
with odd values, now and then on a variable of another type, getters, reset, the FMU state
functions), each call's status noted. A sequence's verdict is one of
    clean       no signal, returned in time, and every OK getter gave finite values
    crash       the child died of a signal (SIGSEGV, SIGABRT, ...)
    hang        the child did not finish within the timeout (killed)
    nonsense    a call answered OK and a getter then gave a NaN or an infinity
Exit code 0 when every sequence is clean, 1 otherwise; --json writes every finding with the
calls that led to it (the seed and the index replay it). Kept free of project imports: it needs
only fmpy and numpy, like the FMUs' users.
"""
from __future__ import annotations

import argparse
import faulthandler
import json
import math
import os
import random
import select
import signal
import sys
import time
from collections import Counter

from fmpy import extract, read_model_description

ODD_NUMBERS = (float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 0.0, -1.0, 5e-324)
ODD_INTEGERS = (0, -1, 1, 2, 9, 2 ** 31 - 1, -2 ** 31)
ODD_TEXTS = ("", "x" * 100_000, "/dev/zero", "/nonexistent.csv", "constant", "\u00e9\u4e2d")
STEPS = (1e-3, 1e-4, 0.0, -1e-3, -1.0, 1000.0, float("nan"), float("inf"))


class Target:
    """One FMU, extracted once: what the calls need to know of it."""

    def __init__(self, path: str):
        self.path = path
        self.md = read_model_description(path)
        self.fmi = int(self.md.fmiVersion[0])
        self.folder = extract(path)
        reals = [v for v in self.md.modelVariables if v.type in ("Real", "Float64")]
        self.reals = [v.valueReference for v in reals]
        self.outputs = [v.valueReference for v in reals if v.causality == "output"]
        self.inputs = [v.valueReference for v in reals if v.causality == "input"]
        self.others = {kind: [v.valueReference for v in self.md.modelVariables if v.type in types]
                       for kind, types in (("integer", ("Integer", "Int32")), ("boolean", ("Boolean",)),
                                           ("string", ("String",)))}

    def instantiate(self):
        if self.fmi == 2:
            from fmpy.fmi2 import FMU2Slave as Slave
        else:
            from fmpy.fmi3 import FMU3Slave as Slave
        fmu = Slave(guid=self.md.guid, unzipDirectory=self.folder,
                    modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="fuzzed")
        fmu.instantiate(loggingOn=False)
        return fmu


def _calls(target: Target, fmu, rng: random.Random, clock: list[float]):
    """The vocabulary: name -> a function making one random call (returns values read, or None)."""
    v2 = target.fmi == 2

    def some(values):
        return rng.choice(values)

    def time_point():   # mostly where the FMU is, sometimes elsewhere
        return clock[0] if rng.random() < 0.7 else some((0.0, 3.0, -1.0, clock[0] - 1e-3, float("nan"), float("inf")))

    def setup():
        if v2:
            fmu.setupExperiment(startTime=some((0.0, 0.0, 1.0, float("nan"))))
        return None

    def enter():
        fmu.enterInitializationMode() if v2 else fmu.enterInitializationMode(startTime=0.0)

    def do_step():
        t, h = time_point(), some(STEPS)
        fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        if math.isfinite(t) and math.isfinite(h):
            clock[0] = t + h

    def set_real():
        vrs = rng.sample(target.reals, k=min(len(target.reals), rng.randint(1, 3)))
        values = [some(ODD_NUMBERS) if rng.random() < 0.4 else rng.uniform(-10, 10) for _ in vrs]
        (fmu.setReal if v2 else fmu.setFloat64)(vrs, values)

    def set_input():
        if target.inputs:
            vr = some(target.inputs)
            (fmu.setReal if v2 else fmu.setFloat64)([vr], [some(ODD_NUMBERS) if rng.random() < 0.2 else
                                                           rng.uniform(-100, 100)])

    def set_other():   # Integer, Boolean, String setters, now and then on a variable of another type
        kind = some(("integer", "boolean", "string"))
        pool = target.others[kind] + (target.reals[:1] if rng.random() < 0.2 else [])
        if not pool:
            return
        vrs = rng.sample(pool, k=min(len(pool), rng.randint(1, 2)))
        if kind == "integer":
            (fmu.setInteger if v2 else fmu.setInt32)(vrs, [some(ODD_INTEGERS) for _ in vrs])
        elif kind == "boolean":
            fmu.setBoolean(vrs, [some((True, False)) for _ in vrs])
        else:
            fmu.setString(vrs, [some(ODD_TEXTS) for _ in vrs])

    def get_outputs():
        return list((fmu.getReal if v2 else fmu.getFloat64)(target.outputs))

    def fmu_state():
        state = fmu.getFMUState() if not v2 else fmu.getFMUstate()
        (fmu.setFMUState if not v2 else fmu.setFMUstate)(state)

    return {"setup": setup, "enter": enter, "exit": fmu.exitInitializationMode, "step": do_step,
            "set_real": set_real, "set_other": set_other, "set_input": set_input, "get": get_outputs,
            "terminate": fmu.terminate,
            "reset": fmu.reset, "fmu_state": fmu_state}


# a valid run is the likeliest path, so that the deep states are reached
WEIGHTS = {"setup": 2, "enter": 3, "exit": 3, "step": 10, "set_real": 3, "set_other": 2, "set_input": 4, "get": 6,
           "terminate": 1, "reset": 1, "fmu_state": 1}


def run_sequence(target: Target, fmu, seed: int, write) -> None:
    """In the child: one sequence; writes one JSON line per call, and a last line if nonsense."""
    from fmpy.fmi1 import FMICallException
    rng = random.Random(seed)
    clock = [0.0]
    calls = _calls(target, fmu, rng, clock)
    names, weights = list(WEIGHTS), list(WEIGHTS.values())
    for _ in range(rng.randint(3, 30)):
        name = rng.choices(names, weights)[0]
        try:
            values = calls[name]()
            status = "ok"
        except FMICallException as err:
            values, status = None, f"status {err.status}"
        except Exception as err:   # fmpy raising for other reasons (its own argument checks)
            values, status = None, type(err).__name__
        write({"call": name, "status": status})
        if status == "ok" and values and not all(math.isfinite(v) for v in values):
            write({"nonsense": f"{name} answered OK with {values}"})
            return


def fuzz(target: Target, sequences: int, seed: int, timeout: float) -> list[dict]:
    """Every sequence's verdict: {"fmu", "seed", "verdict", "calls", "detail"}."""
    fmu = target.instantiate()
    verdicts = []
    for index in range(sequences):
        sequence_seed = seed * 1_000_003 + index
        read, write_end = os.pipe()
        pid = os.fork()
        if pid == 0:   # the child: never returns
            os.close(read)
            faulthandler.disable()   # a crash is the verdict, not a traceback on the parent's stderr
            quiet = os.open(os.devnull, os.O_WRONLY)   # fmpy prints the FMU's messages
            os.dup2(quiet, 1)
            os.dup2(quiet, 2)
            out = os.fdopen(write_end, "w", buffering=1)
            try:
                run_sequence(target, fmu, sequence_seed, lambda record: out.write(json.dumps(record) + "\n"))
                out.flush()
            finally:
                os._exit(0)
        os.close(write_end)
        lines, deadline, buffer = [], time.monotonic() + timeout, b""
        with os.fdopen(read, "rb") as pipe:
            while True:
                left = deadline - time.monotonic()
                ready = select.select([pipe], [], [], max(0.0, left))[0] if left > 0 else []
                if not ready:
                    break
                chunk = os.read(pipe.fileno(), 65536)
                if not chunk:
                    break
                buffer += chunk
        lines = [json.loads(line) for line in buffer.decode().splitlines() if line.strip()]
        finished, status = os.waitpid(pid, os.WNOHANG)
        while finished == 0 and time.monotonic() < deadline:   # the pipe closes just before the exit
            time.sleep(0.001)
            finished, status = os.waitpid(pid, os.WNOHANG)
        if finished == 0:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            verdict, detail = "hang", f"no end within {timeout} s"
        elif os.WIFSIGNALED(status):
            verdict, detail = "crash", signal.Signals(os.WTERMSIG(status)).name
        elif any("nonsense" in line for line in lines):
            verdict, detail = "nonsense", next(line["nonsense"] for line in lines if "nonsense" in line)
        else:
            verdict, detail = "clean", ""
        verdicts.append({"fmu": target.path, "fmi": target.fmi, "seed": sequence_seed,
                         "verdict": verdict, "detail": detail,
                         "calls": [f"{line['call']}: {line['status']}" for line in lines if "call" in line]})
    return verdicts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("fmus", nargs="+")
    p.add_argument("--sequences", type=int, default=50, help="per FMU (default 50)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--timeout", type=float, default=20.0, help="seconds per sequence before it counts as a hang")
    p.add_argument("--json", help="write every verdict here")
    args = p.parse_args(argv)
    every = []
    for path in args.fmus:
        target = Target(path)
        verdicts = fuzz(target, args.sequences, args.seed, args.timeout)
        counts = Counter(v["verdict"] for v in verdicts)
        print(f"{path} (FMI {target.fmi}): " + ", ".join(f"{k} {n}" for k, n in sorted(counts.items())), flush=True)
        for v in verdicts:
            if v["verdict"] != "clean":
                print(f"  {v['verdict']} (seed {v['seed']}): {v['detail']}; calls: {', '.join(v['calls'])}")
        every += verdicts
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(every, handle, indent=1)
    return 0 if all(v["verdict"] == "clean" for v in every) else 1


if __name__ == "__main__":
    sys.exit(main())
