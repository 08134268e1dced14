"""Run an SSP file exported by `teleop export-ssp` in CoFmuPy and write every FMU output to a CSV.

    python cofmupy_runner.py SYSTEM.ssp STEP STOP OUT.csv

Run with the interpreter of an environment that has cofmupy (it pins its own fmpy and
pythonfmu); kept free of project imports. CoFmuPy reads no SSP: its JSON configuration is
built here from the SSD's components and connections and the parameter set
resources/scenario.ssv (the values as the file types them: Real, Integer, Boolean, String).
"""
from __future__ import annotations

import csv
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
TYPED = {"Real": float, "Integer": int, "Boolean": lambda text: text in ("true", "1"), "String": str}


def configuration(ssp: Path, folder: Path) -> tuple[dict, list[tuple[str, str]]]:
    """CoFmuPy's configuration of the SSP (its FMUs unpacked into `folder`) and the outputs."""
    with zipfile.ZipFile(ssp) as z:
        z.extractall(folder)
    ssd = ET.parse(folder / "SystemStructure.ssd").getroot()
    values: dict[str, dict] = {}
    for p in ET.parse(folder / "resources" / "scenario.ssv").getroot().iter(f"{{{NS['ssv']}}}Parameter"):
        typed = next(iter(p))
        instance, _, name = p.get("name").partition(".")
        values.setdefault(instance, {})[name] = TYPED[typed.tag.rpartition("}")[2]](typed.get("value"))
    fmus, outputs = [], []
    for comp in ssd.iter(f"{{{NS['ssd']}}}Component"):
        name = comp.get("name")
        fmus.append({"id": name, "path": str(folder / comp.get("source")), "initialization": values.get(name, {})})
        outputs += [(name, c.get("name")) for c in comp.iter(f"{{{NS['ssd']}}}Connector") if c.get("kind") == "output"]
    connections = [{"source": {"id": c.get("startElement"), "variable": c.get("startConnector")},
                    "target": {"id": c.get("endElement"), "variable": c.get("endConnector")}}
                   for c in ssd.iter(f"{{{NS['ssd']}}}Connection")]
    return {"fmus": fmus, "connections": connections, "cosim_method": "jacobi"}, outputs


def main(argv: list[str]) -> int:
    ssp, step, stop, out = Path(argv[1]), float(argv[2]), float(argv[3]), Path(argv[4])
    from cofmupy import Coordinator
    with tempfile.TemporaryDirectory() as folder:
        config, outputs = configuration(ssp, Path(folder))
        coordinator = Coordinator()
        coordinator.start(conf_path=config)
        rows = []
        for k in range(round(stop / step) + 1):
            handlers = coordinator.master.fmu_handlers
            rows.append([k * step] + [float(handlers[inst].get_variable(var)[0]) for inst, var in outputs])
            if k < round(stop / step):
                coordinator.do_step(step)
    with open(out, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["time"] + [f"{inst}.{var}" for inst, var in outputs])
        writer.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
