"""FMU Channel: the communication channel between the sites, a delay line for four signals u1..u4 -> y1..y4 with a fixed delay and optional jitter and packet loss (seeded)."""
import pathlib
import runpy
import sys

# pythonfmu re-runs this file at every instantiation with the first instance's globals, whose
# __file__ may name a deleted folder; sys.path[0] is then the new instance's resources folder.
_here = next(p for p in (pathlib.Path(__file__).parent, pathlib.Path(sys.path[0])) if (p / "fmisupport").is_dir())
runpy.run_path(str(_here / "fmisupport" / "bootstrap.py"), {"script_globals": globals()})

from pythonfmu import Fmi2Slave  # noqa: E402  (after the bootstrap, on purpose)

from fmisupport import fmu_class
from fmisupport.channel_fmu import ChannelAdapter


@fmu_class(ChannelAdapter)
class Channel(Fmi2Slave):
    """the communication channel between the sites, a delay line for four signals u1..u4 -> y1..y4 with a fixed delay and optional jitter and packet loss (seeded)"""
