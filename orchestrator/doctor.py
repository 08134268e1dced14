"""`teleop doctor`: can this machine run the FMUs, what is missing, and the commands that fix it.

The FMUs are pythonfmu FMUs: they load only into a process that already runs Python (fmpy,
libcosimpy, ecospy are such hosts; a non-Python host must preload libpython). Their own code
needs only the standard library; fmpy, which teleop and this check use, needs numpy. Every FMU
found is loaded and stepped in a fresh process of the host interpreter (`--python`, default
this one), because all pythonfmu FMUs of one process share its interpreter. Optional tools
(libcosim, ecos, fmutool) are reported too; only the required checks decide the exit code.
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
import zipfile
from dataclasses import dataclass
from pathlib import Path

MIN_PYTHON = (3, 11)        # teleop itself (pyproject.toml); the FMUs ran on 3.11 to 3.13
PROBE_TIMEOUT = 120.0

# run in the host interpreter: what it has
HOST_PROBE = r"""
import json, os, sys, sysconfig
out = {"version": sys.version.split()[0], "version_info": list(sys.version_info[:3]), "executable": sys.executable}
for name in ("numpy", "fmpy"):
    try:
        out[name] = getattr(__import__(name), "__version__", "?")
    except Exception as err:
        out[name] = None
        out[name + "_error"] = f"{type(err).__name__}: {err}"
libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
path = os.path.join(libdir, soname) if libdir and soname else ""
out["libpython"] = path if ".so" in os.path.basename(path) and os.path.exists(path) else None
out["shared"] = bool(sysconfig.get_config_var("Py_ENABLE_SHARED"))
print(json.dumps(out))
"""

# run in the host interpreter, one FMU per process: load it and take a few steps
FMU_PROBE = r"""
import json, sys
log = []
def logger(component, instance, status, category, message):
    log.append(message.decode("utf-8", "replace") if message else "")
try:
    from fmpy import simulate_fmu
    result = simulate_fmu(sys.argv[1], stop_time=0.005, output_interval=0.001, logger=logger, debug_logging=True)
    print(json.dumps({"ok": len(result) == 6, "steps": len(result) - 1, "log": log[-5:]}))
except Exception as err:
    print(json.dumps({"ok": False, "error": f"{type(err).__name__}: {err}", "log": log[-10:]}))
"""

ECOS_PROBE = "import ecospy; print(ecospy.EcosLib.version())"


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
    from fmpy import platform, read_model_description
    md = read_model_description(str(path))
    identifier = md.coSimulation.modelIdentifier if md.coSimulation else None
    if identifier is None:
        return False, "not a co-simulation FMU"
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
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
        fmus = sorted(Path(fmu_dir).glob("*.fmu"))
        if not Path(fmu_dir).is_dir() or not fmus:
            checks.append(Check(f"FMUs in {fmu_dir}", False, "none found",
                                fix="build them: make fmus (or give --fmu-dir)"))
        elif host["fmpy"] is None:
            checks.append(Check(f"FMUs in {fmu_dir}", False, f"{len(fmus)} found, not tried: the host has no fmpy",
                                fix=f"{shlex.quote(python)} -m pip install {_pin('fmpy')}"))
        else:
            with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:
                checks += list(pool.map(lambda p: _fmu(python, p, cwd), fmus))
        if host["libpython"]:
            checks.append(Check("libpython for non-Python hosts", True,
                                f"{host['libpython']}: a host that is not a Python program must preload it, "
                                f"e.g. LD_PRELOAD={shlex.quote(host['libpython'])} TOOL ...", required=False))
        else:
            checks.append(Check("libpython for non-Python hosts", False,
                                f"{host['executable']} has no shared libpython: only Python hosts (fmpy, libcosimpy, "
                                "ecospy) can load the FMUs", required=False,
                                fix="use a Python built with --enable-shared (e.g. the distribution's python3) "
                                    "for non-Python hosts"))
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
