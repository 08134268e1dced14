"""The FMUs' native loader: makes pythonfmu FMUs loadable by any FMI host, not only Python ones,
and makes them survive any host (the FMI state machine, bad arguments refused).

pythonfmu 0.7.0 (FMI 2.0) and pythonfmu3 0.3.4 (FMI 3.0) put one library in an FMU,
`binaries/<platform>/<modelIdentifier>.so`, which does not link libpython (it loads only into a
process that already has Python symbols) and lets the embedded interpreter take its standard
library from the first `python3` on the host's PATH. `python -m fmus.native.install FMU [FMU ...]`
(run by `make fmus` and `make fmus3`) replaces it, in place and idempotently, by a small C library
of ours (loader.c for FMI 2.0, loader3.c for FMI 3.0, both on core.h; compiled once with the
machine's cc and cached in build/native/) and moves pythonfmu's library beside it:

    binaries/<platform>/<modelIdentifier>.so     the loader (what every host opens)
    binaries/<platform>/pythonfmu-export.so      pythonfmu's library, unchanged
    binaries/<platform>/teleop-fmu-loader.cfg    what the loader needs to know, recorded at install

(<platform>: linux64 for FMI 2.0, x86_64-linux for FMI 3.0.)

The .cfg records the FMU's GUID (instantiation token), its variables and the Python that built it: its version, its shared libpython
(sysconfig LIBDIR/INSTSONAME) and its home (sys.base_prefix). On the first fmi2Instantiate the
loader uses the interpreter of the process if there is one (fmpy, libcosimpy, ecospy hosts);
otherwise it loads libpython with RTLD_GLOBAL (environment variable TELEOP_FMU_LIBPYTHON, else the
recorded one, else libpythonX.Y from the usual places) and initialises it isolated from the
host's environment, with the recorded home (TELEOP_FMU_PYTHONHOME overrides), then releases the
GIL. It also normalises the resource URI (file:/p, file:///p, file://localhost/p, percent
escapes), refuses a wrong GUID, enforces the FMI state machine, and makes pythonfmu's error messages (the Python exception that
stopped the model, say) reach the host's logger whatever the host's logging settings. See
loader.c for the details and docs/INTEROP.md for what a host machine needs.

probe.c is a minimal C host used by `teleop doctor` to load an FMU in a clean environment.
"""
from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent
# the loader's front for each FMI version, and what they share
LOADER_SOURCES = {2: HERE / "loader.c", 3: HERE / "loader3.c"}
LOADER_CORE = HERE / "core.h"
# the platform folder under binaries/ of each FMI version
BINARY_FOLDERS = {2: "linux64", 3: "x86_64-linux"}
PROBE_SOURCE = HERE / "probe.c"
CONFIG_NAME = "teleop-fmu-loader.cfg"
PYTHONFMU_LIBRARY = "pythonfmu-export.so"
LOADER_ID = b"TELEOP_FMU_LOADER 1"
ENV_LIBPYTHON = "TELEOP_FMU_LIBPYTHON"
ENV_HOME = "TELEOP_FMU_PYTHONHOME"
