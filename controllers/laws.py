"""The four laws by name, with their gain records (paper gains as defaults)."""
from controllers.dc import DC, DCGains
from controllers.mssmc import MSSMC, MSSMCGains
from controllers.ndob import NDOB, NDOBGains
from controllers.occ import OCC, OCCGains

LAWS = {"ndob": (NDOB, NDOBGains), "occ": (OCC, OCCGains), "dc": (DC, DCGains), "mssmc": (MSSMC, MSSMCGains)}


def make_law(name: str, model, **gains):
    """Law `name` with the model knowledge `model` and gains overriding the paper's."""
    if name not in LAWS:
        raise ValueError(f"controller = {name!r}: expected one of {', '.join(LAWS)}")
    cls, gains_cls = LAWS[name]
    return cls(model, gains_cls(**gains))
