"""The reference for fmi2_host.c: the same SPEC run through fmpy's FMU2Slave, the same calls in
the same order (Jacobi exchange, start values after setupExperiment, the state functions, refused).

Usage: python -I fmpy_host.py SPEC OUT.csv (see fmi2_host.c for SPEC). Kept free of project
imports: the FMUs bring their own code. fmpy builds the resource URI itself.
"""
import sys
from pathlib import Path

from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave


def main(spec_path, out_path):
    fmus, insts, starts, links, records, states = {}, {}, [], [], [], {}
    run = None
    for line in Path(spec_path).read_text().splitlines():
        if not line or line.startswith("#"):
            continue
        kind, *f = line.split("\t")
        if kind == "fmu":
            binary = Path(f[1])
            fmus[f[0]] = (binary.parents[2], binary.stem)
        elif kind == "instance":
            folder, identifier = fmus[f[1]]
            fmu = FMU2Slave(guid=f[2], unzipDirectory=str(folder), modelIdentifier=identifier, instanceName=f[0])
            fmu.instantiate(loggingOn=f[4] == "1")
            insts[f[0]] = fmu
        elif kind in ("real", "integer", "boolean", "string"):
            starts.append((kind, f[0], int(f[1]), f[2]))
        elif kind == "connect":
            links.append((f[0], int(f[1]), f[2], int(f[3])))
        elif kind == "record":
            records.append((f[0], int(f[1]), f[2]))
        elif kind == "state":
            states[f[0]] = int(f[1])
        elif kind == "run":
            run = tuple(map(float, f[:3]))
        elif kind in ("getstring", "unsupported", "reset", "parallel"):
            pass
        else:
            raise SystemExit(f"bad line: {line}")
    start, stop, step = run
    for fmu in insts.values():
        fmu.setupExperiment(startTime=start, stopTime=stop)
    for kind, name, vr, value in starts:
        fmu = insts[name]
        if kind == "real":
            fmu.setReal([vr], [float(value)])
        elif kind == "integer":
            fmu.setInteger([vr], [int(value)])
        elif kind == "boolean":
            fmu.setBoolean([vr], [value != "0"])
        else:
            fmu.setString([vr], [value])
    for fmu in insts.values():
        fmu.enterInitializationMode()
    for fmu in insts.values():
        fmu.exitInitializationMode()
    n = int((stop - start) / step + 0.5)
    rows = []
    for k in range(n + 1):
        t = start + k * step
        rows.append([t] + [insts[name].getReal([vr])[0] for name, vr, _ in records])
        if k == n:
            break
        values = [insts[a].getReal([va])[0] for a, va, _, _ in links]
        for (_, _, b, vb), value in zip(links, values):
            insts[b].setReal([vb], [value])
        for name, fmu in insts.items():
            if states.get(name) == k:   # refused (canGetAndSetFMUstate = false): the run goes on
                try:
                    fmu.getFMUstate()
                except FMICallException:
                    pass
                else:
                    raise SystemExit(f"{name}: fmi2GetFMUstate answered OK, but the FMU cannot save its state")
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=step)
    for fmu in insts.values():
        fmu.terminate()
        fmu.freeInstance()
    with open(out_path, "w") as out:
        out.write(",".join(["time"] + [c for _, _, c in records]) + "\n")
        for row in rows:
            out.write(",".join(repr(v) for v in row) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:])
