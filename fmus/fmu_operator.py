"""FMU Operator: the human operator's force on the master, f_h = f_rh(t) - b_h x_m' - k_h (x_m - x_m0), eq. (4) (Case I defaults)."""
import pathlib
import runpy
import sys

# pythonfmu re-runs this file at every instantiation with the first instance's globals, whose
# __file__ may name a deleted folder; sys.path[0] is then the new instance's resources folder.
_here = next(p for p in (pathlib.Path(__file__).parent, pathlib.Path(sys.path[0])) if (p / "fmisupport").is_dir())
runpy.run_path(str(_here / "fmisupport" / "bootstrap.py"), {"script_globals": globals()})

from pythonfmu import Fmi2Slave  # noqa: E402  (after the bootstrap, on purpose)

from fmisupport import fmu_class
from fmisupport.contact_fmu import ContactAdapter
from plant.interaction import ImpedanceParams
from plant.profiles import ProfileSpec


@fmu_class(ContactAdapter, impedance=ImpedanceParams(b=200.0, k=100.0, x0=0.0),
           force=ProfileSpec(profile="constant", offset=1.0))
class Operator(Fmi2Slave):
    """the human operator's force on the master, f_h = f_rh(t) - b_h x_m' - k_h (x_m - x_m0), eq. (4) (Case I defaults)"""
