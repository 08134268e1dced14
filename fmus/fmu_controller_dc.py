"""FMU ControllerDC: diagonalization control with modal-space disturbance observers, eq. (18)-(21); inputs q_m, qd_m, q_s, qd_s, f_h, f_e, f_rh_dot, f_re_dot, outputs tau_m, tau_s."""
import pathlib
import runpy
import sys

# pythonfmu re-runs this file at every instantiation with the first instance's globals, whose
# __file__ may name a deleted folder; sys.path[0] is then the new instance's resources folder.
_here = next(p for p in (pathlib.Path(__file__).parent, pathlib.Path(sys.path[0])) if (p / "fmisupport").is_dir())
runpy.run_path(str(_here / "fmisupport" / "bootstrap.py"), {"script_globals": globals()})

from pythonfmu import Fmi2Slave  # noqa: E402  (after the bootstrap, on purpose)

from fmisupport import fmu_class
from fmisupport.controller_fmu import ControllerAdapter


@fmu_class(ControllerAdapter, law="dc")
class ControllerDC(Fmi2Slave):
    """diagonalization control with modal-space disturbance observers, eq. (18)-(21); inputs q_m, qd_m, q_s, qd_s, f_h, f_e, f_rh_dot, f_re_dot, outputs tau_m, tau_s"""
