"""`teleop doctor`: can this machine run the FMUs, what is missing, and the commands that fix it.

The FMUs are pythonfmu FMUs with this project's loader (fmus/native) as their binary: in a
process that already runs Python (fmpy, libcosimpy, ecospy) they use its interpreter; in any
other host the loader loads and starts the Python the FMUs were built with (recorded in each
FMU: binaries/linux64/teleop-fmu-loader.cfg; TELEOP_FMU_LIBPYTHON and TELEOP_FMU_PYTHONHOME
point it elsewhere). Their own code needs only that Python's standard library, not numpy;
fmpy, which teleop and this check use, needs numpy. Every FMU found is loaded and stepped in a
fresh process of the host interpreter (`--python`, default this one), because all pythonfmu
FMUs of one process share its interpreter, and, when a C compiler is at hand, in a small C
program (fmus/native/probe.c) run in a clean environment (env -i PATH=/usr/bin:/bin, nothing
preloaded), as a host that is not Python would run it. Optional tools (libcosim, ecos,
fmutool) are reported too; only the required checks decide the exit code.
"""
from __future__ import annotations

import concurrent.futures
import ctypes.util
import importlib.metadata
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import zipfile
from dataclasses import dataclass
from pathlib import Path

MIN_PYTHON = (3, 11)        # teleop itself (pyproject.toml); the FMUs ran on 3.11 to 3.13
PROBE_TIMEOUT = 120.0
# fmpy validates a model description against its XML schema with lxml, whose schema parsing is
# not safe from several threads at once (seen: "Internal error: xmlSchemaPValAttrNodeValue, the
# given type is not a built-in type" for every FMU of a doctor run): one reader at a time
_READING = threading.Lock()

# run in the host interpreter: what it has
HOST_PROBE = r"""
import json, sys
out = {"version": sys.version.split()[0], "version_info": list(sys.version_info[:3]), "executable": sys.executable}
for name in ("numpy", "fmpy"):
    try:
        out[name] = getattr(__import__(name), "__version__", "?")
    except Exception as err:
        out[name] = None
        out[name + "_error"] = f"{type(err).__name__}: {err}"
print(json.dumps(out))
"""

# run in the host interpreter, one FMU per process: load it and take a few steps
FMU_PROBE = r"""
import json, sys
log = []
def logger(*args):   # FMI 2.0: (component, instance, status, category, message); FMI 3.0: no instance
    message = args[-1]
    log.append(message.decode("utf-8", "replace") if message else "")
try:
    from fmpy import simulate_fmu
    result = simulate_fmu(sys.argv[1], stop_time=0.005, output_interval=0.001, logger=logger, debug_logging=True)
    print(json.dumps({"ok": len(result) == 6, "steps": len(result) - 1, "log": log[-5:]}))
except Exception as err:
    print(json.dumps({"ok": False, "error": f"{type(err).__name__}: {err}", "log": log[-10:]}))
"""

ECOS_PROBE = "import ecospy; print(ecospy.EcosLib.version())"

# the FMUs' loader (fmus/native): its record in each FMU, and the C host that tries it
LOADER_FOLDERS = ("linux64", "x86_64-linux")   # FMI 2.0, FMI 3.0
LOADER_ID = b"TELEOP_FMU_LOADER"
LOADER_VARIABLES = ("TELEOP_FMU_LIBPYTHON", "TELEOP_FMU_PYTHONHOME")
PROBE_SOURCE = Path(__file__).resolve().parents[1] / "fmus" / "native" / "probe.c"
CLEAN_ENV = {"PATH": "/usr/bin:/bin"}


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str
    required: bool = True
    fix: str = ""


def _pin(name: str) -> str:
    """`name==version` as installed next to teleop, else `name`."""
    try:
        return f"{name}=={importlib.metadata.version(name)}"
    except importlib.metadata.PackageNotFoundError:
        return name


def _run(args: list[str], env: dict | None = None, cwd: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=PROBE_TIMEOUT, env=env, cwd=cwd)


def _host(python: str, cwd: str) -> tuple[dict | None, str]:
    try:
        proc = _run([python, "-I", "-c", HOST_PROBE], cwd=cwd)
    except (OSError, subprocess.TimeoutExpired) as err:
        return None, f"{type(err).__name__}: {err}"
    if proc.returncode != 0:
        return None, (proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
    return json.loads(proc.stdout), ""


def _platform_binary(path: Path) -> tuple[bool, str]:
    from fmpy import platform, platform_tuple, read_model_description, sharedLibraryExtension
    with _READING:
        md = read_model_description(str(path))
    identifier = md.coSimulation.modelIdentifier if md.coSimulation else None
    if identifier is None:
        return False, "not a co-simulation FMU"
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    if md.fmiVersion.startswith("3."):   # FMI 3.0 names the folder by platform tuple (x86_64-linux)
        platform, suffix = platform_tuple, sharedLibraryExtension
    else:
        suffix = {"linux64": ".so", "darwin64": ".dylib", "win64": ".dll", "win32": ".dll"}.get(platform, "")
    if f"binaries/{platform}/{identifier}{suffix}" in names:
        return True, platform
    have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
    return False, f"no binary for {platform} (it has: {', '.join(have) or 'none'})"


def _fmu(python: str, path: Path, cwd: str) -> Check:
    try:
        has_binary, where = _platform_binary(path)
    except Exception as err:  # fmpy raises various types for unreadable archives
        return Check(f"FMU {path.name}", False, f"cannot read {path}: {err}", fix="rebuild the FMUs: make fmus")
    if not has_binary:
        return Check(f"FMU {path.name}", False, where, fix="rebuild the FMUs on this platform: make fmus")
    try:
        proc = _run([python, "-I", "-c", FMU_PROBE, str(path)], cwd=cwd)
        result = json.loads(proc.stdout.strip().splitlines()[-1]) if proc.stdout.strip() else None
    except (OSError, subprocess.TimeoutExpired, ValueError) as err:
        return Check(f"FMU {path.name}", False, f"the probe process failed: {err}")
    if result is None:
        return Check(f"FMU {path.name}", False, f"the probe process died (exit code {proc.returncode}): "
                     f"{proc.stderr.strip()[-500:]}")
    if result["ok"]:
        return Check(f"FMU {path.name}", True, f"loads and steps in {python} ({where})")
    log = "; ".join(line for line in result.get("log", []) if line)
    detail = f"{result.get('error') or 'stopped early'}" + (f"; FMU log: {log}" if log else "")
    fix = ""
    if "numpy" in log or "numpy" in detail:
        fix = f"{shlex.quote(python)} -m pip install {_pin('numpy')}"
    return Check(f"FMU {path.name}", False, detail, fix=fix)


def _loader_record(path: Path) -> dict | None:
    """The loader's record in the FMU (key=value lines; "folder": its binaries/ folder), or None
    when the FMU has no loader."""
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            folder = next((f for f in LOADER_FOLDERS if f"binaries/{f}/teleop-fmu-loader.cfg" in names), None)
            if folder is None:
                return None
            config = z.read(f"binaries/{folder}/teleop-fmu-loader.cfg").decode()
            record = dict(line.split("=", 1) for line in config.splitlines() if "=" in line and not line.startswith("#"))
            main = f"binaries/{folder}/{record.get('model_identifier', '')}.so"
            if main not in names or LOADER_ID not in z.read(main):
                return None
            return {**record, "folder": folder}
    except (OSError, zipfile.BadZipFile, UnicodeDecodeError, ValueError):
        return None


def _has_stdlib(home: str, version: str) -> bool:
    return any((Path(home) / lib / f"python{version}" / "os.py").is_file() for lib in ("lib", "lib64"))


def _overrides() -> dict[str, str]:
    return {k: os.environ[k] for k in LOADER_VARIABLES if os.environ.get(k)}


def _runtime(fmus: list[Path]) -> list[Check]:
    """What the FMUs need from this machine in a host that is not Python: the Python they were
    built with (its shared libpython and standard library), nothing else."""
    records = {p: _loader_record(p) for p in fmus}
    checks = []
    bare = sorted(p.name for p, r in records.items() if r is None)
    if bare:
        checks.append(Check("loader in the FMUs", False,
                            f"{', '.join(bare)}: pythonfmu's own binary only; it loads only into a process that "
                            "already runs Python", required=False,
                            fix="rebuild the FMUs, which installs the loader: make fmus (or python -m "
                                "fmus.native.install FMU ...)"))
    builds = {}
    for path, record in records.items():
        if record is not None:
            key = (record.get("python_version_full", "?"), record.get("python_version", "?"),
                   record.get("libpython", ""), record.get("home", ""))
            builds.setdefault(key, []).append(path.name)
    overrides = _overrides()
    for (full, version, lib, home), names in sorted(builds.items()):
        lib_ok, home_ok = bool(lib) and Path(lib).is_file(), bool(home) and _has_stdlib(home, version)
        detail = (f"{len(names)} FMU(s) built with Python {full}: libpython {lib or '(none recorded)'} "
                  f"{'found' if lib_ok else 'MISSING'}, standard library {home}/lib/python{version} "
                  f"{'found' if home_ok else 'MISSING'}; the FMUs need nothing else (not numpy)")
        if overrides:    # what the loader will use instead (its version may differ)
            lib = overrides.get("TELEOP_FMU_LIBPYTHON", lib)
            lib_ok = Path(lib).is_file()
            if "TELEOP_FMU_PYTHONHOME" in overrides:
                home = overrides["TELEOP_FMU_PYTHONHOME"]
                home_ok = any(Path(home).glob("lib*/python3.*/os.py"))
            detail += ("; overridden here by " + ", ".join(f"{k}={v}" for k, v in overrides.items()) +
                       f": libpython {'found' if lib_ok else 'MISSING'}, home {'found' if home_ok else 'MISSING'}")
        checks.append(Check("Python for non-Python hosts", lib_ok and home_ok, detail, required=False,
                            fix="" if lib_ok and home_ok else
                            f"install Python {full} (with a shared libpython) where it was, or point the FMUs at "
                            f"another Python {version}: export TELEOP_FMU_LIBPYTHON=/path/to/libpython{version}.so.1.0 "
                            f"(and TELEOP_FMU_PYTHONHOME=/its/prefix if its standard library is not in "
                            f"<prefix>/lib/python{version}); or rebuild the FMUs here: make fmus"))
    return checks


def _clean_host(fmus: list[Path], cwd: str) -> Check:
    """Every FMU loaded and stepped by a C program in a clean environment."""
    name = "FMUs in a non-Python host (clean environment)"
    with_loader = [(p, r) for p, r in ((p, _loader_record(p)) for p in fmus) if r is not None]
    cc = shutil.which("cc") or shutil.which("gcc")
    if not with_loader:
        return Check(name, False, "not tried: no FMU has the loader", required=False)
    if not cc or not PROBE_SOURCE.is_file():
        why = "no C compiler (cc)" if not cc else f"{PROBE_SOURCE} is missing"
        return Check(name, False, f"not tried: {why}; the recorded Python is checked above", required=False,
                     fix="install a C compiler (e.g. apt-get install gcc)" if not cc else "")
    probe = Path(cwd) / "fmi_probe"
    try:
        proc = _run([cc, "-O1", "-o", str(probe), str(PROBE_SOURCE), "-ldl"], cwd=cwd)
    except (OSError, subprocess.TimeoutExpired) as err:
        return Check(name, False, f"not tried: {cc} does not run: {err}", required=False)
    if proc.returncode != 0:
        return Check(name, False, f"not tried: compiling {PROBE_SOURCE.name} failed: {proc.stderr.strip()[-300:]}",
                     required=False)
    env = dict(CLEAN_ENV, **_overrides())

    def one(item) -> tuple[str, str] | None:
        path, record = item
        folder = Path(cwd) / "clean" / path.stem
        try:
            with zipfile.ZipFile(path) as z:
                z.extractall(folder)
            binary = folder / "binaries" / record["folder"] / f"{record['model_identifier']}.so"
            # FMI 2.0 names the resources by URI, FMI 3.0 by path (with the trailing separator)
            resources = (folder / "resources").as_uri() if record["folder"] == "linux64" else f"{folder / 'resources'}/"
            run = _run([str(probe), str(binary), record.get("guid", ""), resources], env=env, cwd=cwd)
        except (OSError, KeyError, zipfile.BadZipFile, subprocess.TimeoutExpired) as err:
            return path.name, f"{type(err).__name__}: {err}"
        if run.returncode == 0 and "ok: 5 steps" in run.stdout:
            return None
        lines = [l for l in run.stdout.splitlines() if l.strip()][-3:]
        return path.name, f"exit code {run.returncode}: " + " / ".join(lines)[-600:]

    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:
        failures = [f for f in pool.map(one, with_loader) if f]
    where = "env -i PATH=/usr/bin:/bin" + "".join(f" {k}=..." for k in _overrides()) + ", nothing preloaded"
    if not failures:
        return Check(name, True, f"{len(with_loader)} FMU(s) load and step in a C program ({where})", required=False)
    reasons: dict[str, list[str]] = {}      # the same reason for many FMUs is shown once
    for fmu, reason in failures:
        reasons.setdefault(reason, []).append(fmu)
    return Check(name, False, f"{len(failures)} of {len(with_loader)} fail in a C program ({where}): "
                 + "; ".join(f"{', '.join(fmus)}: {reason}" for reason, fmus in reasons.items()), required=False,
                 fix="see the Python check above; TELEOP_FMU_LIBPYTHON / TELEOP_FMU_PYTHONHOME point the FMUs "
                     "at another Python (docs/INTEROP.md)")


def _tbb_folders() -> list[Path]:
    folders = [Path(sys.prefix) / "lib"]
    found = ctypes.util.find_library("tbb")
    if found and os.path.isabs(found):
        folders.append(Path(found).parent)
    return [f for f in folders if (f / "libtbb.so.12").exists()]


def _optional_tools(cwd: str) -> list[Check]:
    checks = []
    try:
        importlib.metadata.version("libcosimpy")
        proc = _run([sys.executable, "-I", "-c", "import libcosimpy.CosimExecution"], cwd=cwd)
        ok = proc.returncode == 0
        checks.append(Check("libcosim (libcosimpy)", ok, "importable: runs the FMUs and exported SSP files"
                            if ok else proc.stderr.strip()[-300:], required=False,
                            fix="" if ok else f"{shlex.quote(sys.executable)} -m pip install {_pin('libcosimpy')}"))
    except importlib.metadata.PackageNotFoundError:
        checks.append(Check("libcosim (libcosimpy)", False, "not installed", required=False,
                            fix=f"{shlex.quote(sys.executable)} -m pip install libcosimpy==0.0.6"))
    try:
        importlib.metadata.version("ecospy")
    except importlib.metadata.PackageNotFoundError:
        checks.append(Check("ecos (ecospy)", False, "not installed", required=False,
                            fix=f"{shlex.quote(sys.executable)} -m pip install ecospy==0.7.2 tbb==2023.2.0"))
    else:
        proc = _run([sys.executable, "-I", "-c", ECOS_PROBE], cwd=cwd)
        if proc.returncode == 0:
            checks.append(Check("ecos (ecospy)", True, f"ecos {proc.stdout.strip()} importable (libtbb.so.12 found)",
                                required=False))
        else:
            folders = _tbb_folders()
            if not folders:
                checks.append(Check("ecos (ecospy)", False, "ecospy needs libtbb.so.12, which is not installed",
                                    required=False,
                                    fix=f"{shlex.quote(sys.executable)} -m pip install {_pin('tbb')}; then "
                                        f"export LD_LIBRARY_PATH={shlex.quote(str(Path(sys.prefix) / 'lib'))}"
                                        "${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"))
            else:
                env = dict(os.environ, LD_LIBRARY_PATH=os.pathsep.join(
                    [str(folders[0])] + [p for p in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]))
                works = _run([sys.executable, "-I", "-c", ECOS_PROBE], env=env, cwd=cwd).returncode == 0
                checks.append(Check(
                    "ecos (ecospy)", False,
                    f"libtbb.so.12 is in {folders[0]} but not on the library path, which must be set before "
                    f"Python starts" + ("" if works else "; ecospy fails even with it: " + proc.stderr.strip()[-200:]),
                    required=False,
                    fix=f"export LD_LIBRARY_PATH={shlex.quote(str(folders[0]))}"
                        "${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"))
    tool = shutil.which("fmutool") or (str(Path(sys.executable).parent / "fmutool")
                                       if (Path(sys.executable).parent / "fmutool").exists() else None)
    checks.append(Check("fmutool (fmu_manipulation_toolbox)", tool is not None,
                        f"{tool}: `fmutool -input X.fmu -check`" if tool else "not installed", required=False,
                        fix="" if tool else
                        f"{shlex.quote(sys.executable)} -m pip install {_pin('fmu-manipulation-toolbox')}"))
    return checks


def diagnose(fmu_dir: Path, python: str | None = None) -> list[Check]:
    """Every check, in the order of the report."""
    python = python or sys.executable
    checks: list[Check] = []
    me = sys.version_info[:3]
    checks.append(Check(f"Python for teleop ({sys.executable})", me >= MIN_PYTHON,
                        f"{'.'.join(map(str, me))}, needs {'.'.join(map(str, MIN_PYTHON))} or newer",
                        fix="" if me >= MIN_PYTHON else "install Python 3.11+ and re-create the venv: make install"))
    with tempfile.TemporaryDirectory(prefix="teleop-doctor-") as cwd:
        host, error = _host(python, cwd)
        if host is None:
            checks.append(Check(f"host interpreter {python}", False, f"does not run: {error}",
                                fix="give a working Python with --python, e.g. --python python3"))
            return checks
        version = tuple(host["version_info"])
        checks.append(Check(f"host interpreter {host['executable']}", version >= MIN_PYTHON,
                            f"Python {host['version']}, needs {'.'.join(map(str, MIN_PYTHON))} or newer (the FMUs are "
                            "tested on 3.11 to 3.13)",
                            fix="" if version >= MIN_PYTHON else "use Python 3.11 or newer as the host"))
        for name, why in (("numpy", "fmpy and teleop need it; the FMUs themselves need only the standard library"),
                          ("fmpy", "teleop and this check load the FMUs with it")):
            ok = host[name] is not None
            checks.append(Check(f"{name} in the host", ok, f"{name} {host[name]} ({why})" if ok else
                                f"not importable: {host.get(name + '_error')} ({why})",
                                fix="" if ok else f"{shlex.quote(python)} -m pip install {_pin(name)}"))
        fmus = sorted(Path(fmu_dir).resolve().glob("*.fmu"))   # absolute: the probes run in another folder
        if not Path(fmu_dir).is_dir() or not fmus:
            checks.append(Check(f"FMUs in {fmu_dir}", False, "none found",
                                fix="build them: make fmus (or give --fmu-dir)"))
        elif host["fmpy"] is None:
            checks.append(Check(f"FMUs in {fmu_dir}", False, f"{len(fmus)} found, not tried: the host has no fmpy",
                                fix=f"{shlex.quote(python)} -m pip install {_pin('fmpy')}"))
        else:
            with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:
                checks += list(pool.map(lambda p: _fmu(python, p, cwd), fmus))
        if fmus:
            checks += _runtime(fmus)
            checks.append(_clean_host(fmus, cwd))
        checks += _optional_tools(cwd)
    return checks


def report(checks: list[Check]) -> str:
    lines = ["teleop doctor: can this machine run the FMUs?"]
    for c in checks:
        label = "ok  " if c.ok else ("FAIL" if c.required else "warn")
        lines.append(f"  {label}  {c.name}: {c.detail}")
        if c.fix:
            lines.append(f"        fix: {c.fix}")
    failed = [c for c in checks if c.required and not c.ok]
    if failed:
        lines.append(f"result: NOT READY, {len(failed)} required check(s) failed: "
                     + ", ".join(c.name for c in failed))
    else:
        lines.append("result: ready: the FMUs load and step in this Python host"
                     + ("" if all(c.ok for c in checks) else " (optional tools: see warn lines)"))
    return "\n".join(lines)
