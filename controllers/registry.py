"""The controller registry: every bilateral control law by name, with its parts.

Everything that offers a choice of controller reads this table: the FMU build (one FMU per
part, fmus/build.py), the teleoperation systems (studies/system.py wires each part's ports),
the CLI choices, the studies, the references, the benchmark and the tests. Adding a law is
one module (its part classes, controllers/parts.py says what they declare) and one entry here.

A central law has one part, placed at the local site by default (`--placement remote` moves
it); a two-site law has a local part (master site) and a remote part (slave site) that talk
only through the channel. A variant (`variant`) is another law's FMUs with some parameters set:
`wave-dob` is `wave` with a disturbance observer at each site.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, replace
from functools import cached_property

ROLES = ("central", "local", "remote")
# the frontier's groups of laws, in its order
FAMILIES = ("paper", "delay-robust", "observed", "for-contact", "model-mediated")


@dataclass(frozen=True)
class LawEntry:
    """A law by the names of its parts in its module, imported only when the parts are asked
    for: an FMU loads its own law's module, not every law's."""
    name: str                  # the CLI's name
    fmu: str                   # FMU model name (a two-site law: + "Local", "Remote")
    title: str
    module: str                # the law's module
    central: tuple[str, str] | None = None   # a central law: its Law and gains classes
    local: str | None = None   # a two-site law: its part classes
    remote: str | None = None
    # what keeps a law from being linear about its operating point (switching, passivity
    # controllers); "" for a smooth law, whose identified hybrid matrix then stands for it
    nonlinearity: str = ""
    # a two-site law whose parts take the optional site observer (controllers.twosite, parameter L)
    site_observers: bool = False
    # parameter values this entry gives its parts (a variant of another entry's FMUs)
    preset: tuple[tuple[str, float], ...] = ()
    # its group in the frontier (one of FAMILIES; "" for a law the frontier leaves out) and its
    # colour and marker in the figures
    family: str = ""
    marker: tuple[str, str] = ("black", ".")

    def __post_init__(self):
        if (self.central is None) == (self.local is None or self.remote is None):
            raise ValueError(f"law {self.name!r}: expected either a central part or a local and a remote part")
        if self.family and self.family not in FAMILIES:
            raise ValueError(f"law {self.name!r}: family = {self.family!r}, expected one of {', '.join(FAMILIES)}")

    @property
    def two_site(self) -> bool:
        return self.central is None

    @property
    def linear(self) -> bool:
        return not self.nonlinearity

    @property
    def roles(self) -> tuple[str, ...]:
        return ("local", "remote") if self.two_site else ("central",)

    @cached_property
    def parts(self) -> dict[str, type]:
        module = importlib.import_module(self.module)
        if self.two_site:
            parts = {"local": getattr(module, self.local), "remote": getattr(module, self.remote)}
            if self.site_observers:
                from controllers.twosite import with_site_observer
                parts = {role: with_site_observer(cls) for role, cls in parts.items()}
            return parts
        from controllers.parts import continuous
        law_cls, gains_cls = (getattr(module, name) for name in self.central)
        return {"central": continuous(law_cls, gains_cls)}

    def make(self, model, **gains):
        """A central law's object, with the model knowledge `model` and `gains` overriding its
        defaults (the paper's gains)."""
        if self.two_site:
            raise ValueError(f"law {self.name!r} has a local and a remote part, not one law object")
        module = importlib.import_module(self.module)
        law_cls, gains_cls = (getattr(module, name) for name in self.central)
        return law_cls(model, gains_cls(**gains))

    def fmu_name(self, role: str) -> str:
        return self.fmu if role == "central" else self.fmu + role.capitalize()

    @staticmethod
    def instance(role: str) -> str:
        """The part's instance name in a teleoperation system: "controller" (a central law, or
        the local part of a two-site law) or "controller_remote"."""
        return "controller_remote" if role == "remote" else "controller"


def variant(entry: LawEntry, suffix: str, title: str, family: str, marker: tuple[str, str],
            **preset: float) -> LawEntry:
    """`entry`'s FMUs under another name, in `family`, with the parameter values `preset`."""
    return replace(entry, name=f"{entry.name}-{suffix}", title=f"{entry.title}, {title}", family=family,
                   marker=marker, preset=entry.preset + tuple(preset.items()))


OBSERVER_GAIN = 100.0   # rad/s, the variants' site observers: the paper's NDOB gains l_1 = l_2


def _observed(entry: LawEntry, marker: str) -> LawEntry:
    """`entry` with observers at both sites, drawn in its colour with a lighter `marker`."""
    return variant(entry, "dob", "with a disturbance observer at each site", "observed", (entry.marker[0], marker),
                   L=OBSERVER_GAIN)


def _for_contact(entry: LawEntry) -> LawEntry:
    from controllers.design import pd_damping_for_contact
    return variant(entry, "contact", "gains derived for stiff contact (docs/MODEL.md 4.7), observers at both sites",
                   "for-contact", ("black", "h"), L=OBSERVER_GAIN, **pd_damping_for_contact())


_WAVE, _TDPA, _PD_DAMPING = (
    LawEntry("wave", "ControllerWave", "wave-variable (scattering) teleoperation with position-drift correction",
             "controllers.wave", local="Local", remote="Remote", site_observers=True, family="delay-robust",
             marker=("tab:orange", "D")),
    LawEntry("tdpa", "ControllerTDPA", "position-force teleoperation with the time-domain passivity approach on "
             "the channel", "controllers.tdpa", local="Local", remote="Remote",
             nonlinearity="passivity controllers that switch on and off", site_observers=True, family="delay-robust",
             marker=("tab:brown", "P")),
    LawEntry("pd-damping", "ControllerPDDamping", "delayed position-position PD with damping injection",
             "controllers.pd_damping", local="Local", remote="Remote", site_observers=True, family="delay-robust",
             marker=("tab:gray", "X")),
)
_FOUR_CHANNEL = LawEntry("four-channel", "ControllerFourChannel", "four-channel (Lawrence) teleoperation with local "
                         "force feedback and the time-domain passivity approach on its channel",
                         "controllers.four_channel", local="Local", remote="Remote",
                         nonlinearity="passivity controllers that switch on and off", site_observers=True,
                         family="delay-robust", marker=("tab:olive", "<"))
LAWS = {entry.name: entry for entry in (
    LawEntry("ndob", "ControllerNDOB", "the paper's composite nonlinear controller with nonlinear disturbance "
             "observers, eq. (27)-(34)", "controllers.ndob", central=("NDOB", "NDOBGains"), family="paper",
             marker=("tab:red", "o")),
    LawEntry("occ", "ControllerOCC", "oblique coordinate control with workspace disturbance observers, eq. (10)-(14)",
             "controllers.occ", central=("OCC", "OCCGains"), family="paper", marker=("tab:blue", "s")),
    LawEntry("dc", "ControllerDC", "diagonalization control with modal-space disturbance observers, eq. (18)-(21)",
             "controllers.dc", central=("DC", "DCGains"), family="paper", marker=("tab:green", "^")),
    LawEntry("mssmc", "ControllerMSSMC", "modal-space sliding mode control, eq. (24)-(25)",
             "controllers.mssmc", central=("MSSMC", "MSSMCGains"),
             nonlinearity="switching (sliding mode)", family="paper", marker=("tab:purple", "v")),
    LawEntry("pf-pd", "ControllerPFPD", "position-force PD: force reflection at the master, PD position tracking "
             "at the slave", "controllers.pfpd", local="Local", remote="Remote", site_observers=True),
    _WAVE, _TDPA, _PD_DAMPING, _FOUR_CHANNEL,
    LawEntry("mmt", "ControllerMMT", "model-mediated teleoperation: the slave estimates the environment (RLS), "
             "the master renders the estimate; disturbance observers at both sites", "controllers.mmt",
             local="Local", remote="Remote", nonlinearity="online estimation (recursive least squares)",
             family="model-mediated", marker=("tab:cyan", "*")),
    *(_observed(entry, marker) for entry, marker in ((_WAVE, "d"), (_TDPA, "p"), (_PD_DAMPING, "x"),
                                                     (_FOUR_CHANNEL, ">"))),
    _for_contact(_PD_DAMPING),
)}


def in_family(family: str) -> tuple[str, ...]:
    """The laws of a frontier group, in the registry's order."""
    return tuple(name for name, entry in LAWS.items() if entry.family == family)


PAPER = in_family("paper")                    # the paper's four, in its order
DELAY_ROBUST = in_family("delay-robust")      # two-site laws made for delay (passivity, damping)
OBSERVED = in_family("observed")              # the same with local disturbance observers
FOR_CONTACT = in_family("for-contact")        # gains derived for stiff contact
MODEL_MEDIATED = in_family("model-mediated")  # two-site laws that send a model, not a force
FRONTIER = tuple(name for family in FAMILIES for name in in_family(family))


def law(name: str) -> LawEntry:
    if name not in LAWS:
        raise ValueError(f"controller = {name!r}: expected one of {', '.join(LAWS)}")
    return LAWS[name]
