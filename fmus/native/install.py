"""python -m fmus.native.install FMU [FMU ...]: put the native loader into built pythonfmu FMUs.

In place and idempotent, for FMI 2.0 (pythonfmu) and FMI 3.0 (pythonfmu3) FMUs alike:
`binaries/<platform>/<modelIdentifier>.so` becomes the loader (compiled once from loader.c or
loader3.c with the machine's C compiler, cached in build/native/), pythonfmu's library moves to
`binaries/<platform>/pythonfmu-export.so`, and `binaries/<platform>/teleop-fmu-loader.cfg` records
the FMU's GUID or instantiation token, its variables (names, types, which can be set when) and
the Python running this command (the one that built the FMU): its version, shared libpython and
home. Every other member of the archive is kept as it is. Running
it again refreshes the loader and the record and rewrites nothing when nothing changed.
Exit code 0 when every FMU was done, 1 otherwise (the reason on stderr).
"""
from __future__ import annotations

import argparse
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from fmus.native import BINARY_FOLDERS, CONFIG_NAME, HERE, LOADER_CORE, LOADER_ID, LOADER_SOURCES, PYTHONFMU_LIBRARY

ROOT = HERE.parents[1]
CACHE = ROOT / "build" / "native"


class InstallError(Exception):
    pass


def python_facts() -> dict[str, str]:
    """The Python running this (the FMUs' builder) as the loader needs it on another machine."""
    libdir, soname = sysconfig.get_config_var("LIBDIR") or "", sysconfig.get_config_var("INSTSONAME") or ""
    lib = Path(libdir) / soname if libdir and ".so" in soname else None
    return {
        "python_version": f"{sys.version_info.major}.{sys.version_info.minor}",
        "python_version_full": platform.python_version(),
        "libpython": str(lib) if lib is not None and lib.is_file() else "",
        "libpython_soname": soname if ".so" in soname else "",
        "home": sys.base_prefix,
        "executable": getattr(sys, "_base_executable", "") or sys.executable,
    }


def compiler() -> str:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        raise InstallError("no C compiler: install one (e.g. apt-get install gcc) or set CC")
    return cc


def compile_command(cc: str, source: Path, out: Path) -> list[str]:
    include = Path(sysconfig.get_path("include") or "")
    python_h = ["-DTELEOP_WITH_PYTHON_H", f"-I{include}"] if (include / "Python.h").is_file() else []
    return [cc, "-shared", "-fPIC", "-O2", "-std=gnu11", "-Wall", "-Wextra", "-fvisibility=hidden", *python_h,
            "-o", str(out), str(source), "-Wl,-Bsymbolic", "-Wl,-z,defs", "-ldl", "-lpthread"]


def build_loader(fmi: int = 2, cache: Path = CACHE) -> Path:
    """The compiled loader for FMI version `fmi`, built once per source, compiler and Python version."""
    source = LOADER_SOURCES[fmi]
    cc = compiler()
    try:
        version = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired) as err:
        raise InstallError(f"the C compiler {cc} does not run: {err}") from None
    probe = compile_command(cc, source, Path("OUT"))
    key = hashlib.sha256(b"\0".join([source.read_bytes(), LOADER_CORE.read_bytes(), " ".join(probe).encode(),
                                     version.encode(), sys.version.encode()])).hexdigest()[:16]
    out = cache / f"{source.stem}-{key}.so"
    if out.is_file():
        return out
    cache.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".loader-", suffix=".so", dir=cache)
    os.close(fd)
    try:
        proc = subprocess.run(compile_command(cc, source, Path(tmp)), capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            raise InstallError(f"compiling {source} failed:\n{proc.stderr}")
        if LOADER_ID not in Path(tmp).read_bytes():
            raise InstallError(f"the compiled loader lacks its id {LOADER_ID!r}")
        os.replace(tmp, out)            # atomic: parallel builds (make -j) may race here
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


# the loader's four types: FMI 2.0 and FMI 3.0 names (an Enumeration is set as an Integer / Int64)
LOADER_TYPES = {"Real": "real", "Float64": "real", "Integer": "integer", "Int32": "integer",
                "Enumeration": "integer", "Boolean": "boolean", "String": "string"}


def variables(root: ET.Element):
    """(value reference, loader type or None, causality, variability, name) of every variable of
    an FMI 2.0 or FMI 3.0 model description."""
    if root.get("fmiVersion", "").startswith("2"):
        for var in root.iter("ScalarVariable"):
            tag = next((child.tag for child in var if child.tag in LOADER_TYPES), None)
            yield (int(var.get("valueReference")), LOADER_TYPES.get(tag), var.get("causality", "local"),
                   var.get("variability", "continuous"), var.get("name", ""))
        return
    for var in root.find("ModelVariables") or []:
        yield (int(var.get("valueReference")), LOADER_TYPES.get(var.tag), var.get("causality", "local"),
               var.get("variability", "continuous" if var.tag.startswith("Float") else "discrete"),
               var.get("name", ""))


def settable(root: ET.Element) -> dict[str, str]:
    """The loader's lists, from a model description: the value references by type, those that
    can be set before and in initialisation (parameters and inputs: outputs are the model's)
    and in step mode (inputs and tunable parameters); and every variable's name, for messages."""
    kinds = sorted(set(LOADER_TYPES.values()))
    lists = {f"{group}_{kind}": [] for group in ("variables", "settable_init", "settable_step") for kind in kinds}
    names = {}
    for vr, kind, causality, variability, name in variables(root):
        names[f"name.{vr}"] = name
        if kind is None:
            continue
        lists[f"variables_{kind}"].append(vr)
        if causality in ("parameter", "input") and variability != "constant":
            lists[f"settable_init_{kind}"].append(vr)
        if causality == "input" or (causality == "parameter" and variability == "tunable"):
            lists[f"settable_step_{kind}"].append(vr)
    return {**{key: " ".join(map(str, sorted(vrs))) for key, vrs in lists.items()}, **names}


def config_text(model_identifier: str, guid: str, facts: dict[str, str], sets: dict[str, str],
                folder: str = BINARY_FOLDERS[2]) -> str:
    values = {"model_identifier": model_identifier, "guid": guid, "pythonfmu_library": PYTHONFMU_LIBRARY, **facts,
              **sets}
    for key, value in values.items():
        if "\n" in value or "\r" in value:
            raise InstallError(f"{key} = {value!r}: a line break cannot be recorded")
    lines = [f"# teleop FMU loader configuration, read by binaries/{folder}/{model_identifier}.so",
             "# written by python -m fmus.native.install; TELEOP_FMU_LIBPYTHON / TELEOP_FMU_PYTHONHOME override",
             *(f"{k}={v}" for k, v in values.items())]
    return "\n".join(lines) + "\n"


def patch(fmu: Path, loaders: dict[int, bytes], facts: dict[str, str]) -> str:
    """Install the loader (`loaders`: by FMI version) into one FMU: "installed", "updated" or
    "unchanged"."""
    try:
        with zipfile.ZipFile(fmu) as z:
            infos = z.infolist()
            members = {i.filename: z.read(i) for i in infos}
    except (OSError, zipfile.BadZipFile) as err:
        raise InstallError(f"{fmu}: not a readable FMU: {err}") from None
    if "modelDescription.xml" not in members:
        raise InstallError(f"{fmu}: no modelDescription.xml")
    root = ET.fromstring(members["modelDescription.xml"])
    cosim = root.find("CoSimulation")
    fmi = {"2.0": 2, "3.0": 3}.get(root.get("fmiVersion", ""))
    if fmi is None or cosim is None or not cosim.get("modelIdentifier"):
        raise InstallError(f"{fmu}: not an FMI 2.0 or FMI 3.0 co-simulation FMU")
    if fmi not in loaders:
        raise InstallError(f"{fmu}: an FMI {fmi}.0 FMU, but no loader for it was built")
    model_identifier = cosim.get("modelIdentifier")
    guid = root.get("guid" if fmi == 2 else "instantiationToken") or ""
    folder = BINARY_FOLDERS[fmi]
    main, moved, cfg = (f"binaries/{folder}/{name}" for name in (f"{model_identifier}.so", PYTHONFMU_LIBRARY,
                                                                   CONFIG_NAME))
    if main not in members:
        raise InstallError(f"{fmu}: no {main} (not built on Linux?)")
    if LOADER_ID in members[main]:
        if moved not in members:
            raise InstallError(f"{fmu}: {main} is the loader but {moved} is missing: rebuild the FMU")
        pythonfmu, state = members[moved], "updated"
    else:
        if (b"fmi2Instantiate" if fmi == 2 else b"fmi3InstantiateCoSimulation") not in members[main]:
            raise InstallError(f"{fmu}: {main} is not an FMI {fmi}.0 library")
        pythonfmu, state = members[main], "installed"
    wanted = {main: loaders[fmi], moved: pythonfmu,
              cfg: config_text(model_identifier, guid, facts, settable(root), folder).encode()}
    if state == "updated" and all(members.get(k) == v for k, v in wanted.items()):
        return "unchanged"
    template = next(i for i in infos if i.filename == main)
    out_infos: list[tuple[zipfile.ZipInfo, bytes]] = []
    for info in infos:
        if info.filename in (moved, cfg):
            continue
        if info.filename != main:
            out_infos.append((info, members[info.filename]))
            continue
        for name, mode in ((main, 0o755), (moved, 0o755), (cfg, 0o644)):
            new = zipfile.ZipInfo(name, date_time=template.date_time)
            new.compress_type = zipfile.ZIP_DEFLATED
            new.create_system = 3                        # unix: the mode below is meaningful
            new.external_attr = (0o100000 | mode) << 16
            out_infos.append((new, wanted[name]))
    fd, tmp = tempfile.mkstemp(prefix=f".{fmu.name}.", suffix=".tmp", dir=fmu.parent)
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            for info, data in out_infos:
                z.writestr(info, data)
        os.chmod(tmp, fmu.stat().st_mode & 0o7777)
        os.replace(tmp, fmu)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return state


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fmus.native.install", description=__doc__.split("\n\n")[0])
    parser.add_argument("fmus", nargs="+", type=Path, metavar="FMU")
    args = parser.parse_args(argv)
    facts = python_facts()
    if not facts["libpython"]:
        print(f"warning: {sys.executable} has no shared libpython: hosts that are not Python programs will "
              f"need TELEOP_FMU_LIBPYTHON set to a libpython{facts['python_version']}.so", file=sys.stderr)
    try:
        loaders = {fmi: build_loader(fmi).read_bytes() for fmi in LOADER_SOURCES}
    except InstallError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    failed = 0
    for fmu in args.fmus:
        try:
            state = patch(fmu, loaders, facts)
        except InstallError as err:
            print(f"error: {err}", file=sys.stderr)
            failed += 1
            continue
        print(f"{fmu}: loader {state} (Python {facts['python_version_full']}, home {facts['home']})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
