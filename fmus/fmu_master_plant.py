"""FMU MasterPlant: the local-site robot of eq. (1)-(3) (Case I defaults)."""
import pathlib
import runpy
import sys

# pythonfmu re-runs this file at every instantiation with the first instance's globals, whose
# __file__ may name a deleted folder; sys.path[0] is then the new instance's resources folder.
_here = next(p for p in (pathlib.Path(__file__).parent, pathlib.Path(sys.path[0])) if (p / "fmisupport").is_dir())
runpy.run_path(str(_here / "fmisupport" / "bootstrap.py"), {"script_globals": globals()})

from pythonfmu import Fmi2Slave  # noqa: E402  (after the bootstrap, on purpose)

from fmisupport import fmu_class
from fmisupport.plant_fmu import PlantAdapter


@fmu_class(PlantAdapter, q0=0.0)
class MasterPlant(Fmi2Slave):
    """the local-site robot of eq. (1)-(3) (Case I defaults)"""
