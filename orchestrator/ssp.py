"""Systems as SSP 1.0 (System Structure and Parameterization): export, and load as scenario data.

Export (`export_ssp`, `teleop export-ssp`) writes a System as an archive (or a folder):

    SystemStructure.ssd      components (FMUs), connectors, connections, parameter values
                             (inline, one parameter set per component, named PARAMETER_SET),
                             the default experiment with the Open Simulation Platform step
                             annotation, and an annotation with what SSP has no place for
                             (coupling, order, sites, recorded variables, derived signals,
                             metrics, plots, labels), which `teleop run` reads back
    resources/*.fmu          every FMU the system uses, Channel.fmu included
    resources/PARAMETER_SET.ssv  the same parameter values as one set for the whole system
                             (names "instance.variable"), bound to the system

SSP connections have no delay, so a system with delays is exported with Channel FMUs on the
delayed links (orchestrator/channels.py); a Jacobi importer (libcosim, ecos, fmpy.ssp) then
runs it as `teleop run --coupling jacobi` does.

Load (`load_ssp`): an .ssp archive, a folder with SystemStructure.ssd, or an .ssd file,
written by us or not, becomes the same data as a TOML system file (orchestrator/scenario.py),
so orchestrator/checks.py checks it and the master runs it. Supported: one system of FMU
components, connections between them (no transformations), parameter bindings inline or from
.ssv files (at the system or component level; later ones win), the DefaultExperiment and the
OSP annotations FixedStepAlgorithm and StepSizeHint. Everything else is reported as a
problem, all at once.
"""
from __future__ import annotations

import atexit
import json
import shutil
import tempfile
import zipfile
from pathlib import Path
from urllib.parse import unquote, urlparse
from xml.etree import ElementTree as ET

from orchestrator import jsonio
from orchestrator.checks import check_variables
from orchestrator.fmu import describe, named_value
from orchestrator.scenario import merge, system_data
from orchestrator.system import InvalidSystem, System, whole_multiple

NS = {
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "teleop": "urn:teleop-fmi:scenario:1",
}
OSP_ANNOTATION = "com.opensimulationplatform"
TELEOP_ANNOTATION = "org.teleop-fmi.scenario"
FMU_TYPE = "application/x-fmu-sharedlibrary"
SSD_NAME = "SystemStructure.ssd"
PARAMETER_SET = "scenario"     # the name of the parameter sets we write (ecos: sim.init(parameter_set=...))
# SSP 1.0's types of the model-description types (FMI 3.0: the exact counterparts only)
SSV_TYPES = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean", "String": "String",
             "Float64": "Real", "Int32": "Integer"}

for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)


def _q(tag: str) -> str:
    prefix, _, name = tag.partition(":")
    return f"{{{NS[prefix]}}}{name}"


def is_ssp(path: Path) -> bool:
    """An .ssp archive, an .ssd file, or a folder with SystemStructure.ssd."""
    path = Path(path)
    return path.suffix.lower() in (".ssp", ".ssd") or (path.is_dir() and (path / SSD_NAME).is_file())


# -- export --------------------------------------------------------------------------------------
def _number(variable, value):
    """A start value of a variable with named values as its number (an ssv:Integer: what fmpy,
    libcosim and ecos set); any other as it is."""
    return named_value(value, dict(variable.items)) if variable.items else value


def _text(value, kind: str) -> str:
    if kind == "Real":
        return repr(float(value))
    if kind == "Integer":
        return str(int(value))
    if kind == "Boolean":
        return "true" if value else "false"
    return str(value)


def _parameter_set(parent: ET.Element, values: list[tuple[str, str, object]]) -> ET.Element:
    pset = ET.SubElement(parent, _q("ssv:ParameterSet"), {"version": "1.0", "name": PARAMETER_SET})
    params = ET.SubElement(pset, _q("ssv:Parameters"))
    for name, kind, value in values:
        p = ET.SubElement(params, _q("ssv:Parameter"), {"name": name})
        ET.SubElement(p, _q(f"ssv:{kind}"), {"value": _text(value, kind)})
    return pset


def _channel_directions(system: System) -> dict[str, str]:
    """Channel instance -> "forward" (local -> remote) or "backward", from its links' sites."""
    site = {c.name: c.site for c in system.components}
    out = {}
    for name in system.channel_fmus:
        senders = {site[c.source] for c in system.connections if c.target == name}
        receivers = {site[c.target] for c in system.connections if c.source == name}
        if senders == {"local"} and receivers == {"remote"}:
            out[name] = "forward"
        elif senders == {"remote"} and receivers == {"local"}:
            out[name] = "backward"
    return out


def _scenario_annotation(system: System) -> dict:
    """What SSP has no place for, in the shape of the TOML system data."""
    full = system_data(system)
    data = {key: full[key] for key in ("record", "signals", "metrics", "plot", "labels", "summary", "divergence")}
    data["system"] = {key: full["system"][key] for key in ("description", "coupling", "order")}
    # delays live in the Channel FMUs: kept as information for the summary, never re-applied
    # (every SSP connection is loaded with delay 0)
    data["channel"] = {"forward": system.channel["forward"], "backward": system.channel["backward"],
                       "via": "fmu", "instances": _channel_directions(system)}
    data["components"] = {c.name: {"site": c.site} for c in system.components}
    return data


def system_to_ssd(system: System, sources: dict[str, str]) -> ET.Element:
    """The SystemStructureDescription of `system`; `sources` maps an instance to its FMU's path
    in the archive."""
    if any(c.delay > 0 for c in system.connections):
        raise InvalidSystem([f"delay {c.delay!r} s on {c.label}: SSP connections have no delay; export with the "
                             "delays in Channel FMUs (channel.via = \"fmu\")"
                             for c in system.connections if c.delay > 0])
    name = Path(system.source).stem or "system"
    root = ET.Element(_q("ssd:SystemStructureDescription"), {"version": "1.0", "name": name,
                                                            "generationTool": "teleop export-ssp"})
    sysel = ET.SubElement(root, _q("ssd:System"), {"name": name, "description": system.description})
    # the whole parameter set, also as a file (export_ssp writes it) for tools that take one
    ET.SubElement(ET.SubElement(sysel, _q("ssd:ParameterBindings")), _q("ssd:ParameterBinding"),
                  {"source": f"resources/{PARAMETER_SET}.ssv"})
    elements = ET.SubElement(sysel, _q("ssd:Elements"))
    by_name = {c.name: c for c in system.components}
    connected_inputs = {(c.target, c.input) for c in system.connections}
    for name_ in system.order:
        comp = by_name[name_]
        variables = describe(comp.fmu)
        el = ET.SubElement(elements, _q("ssd:Component"), {"name": comp.name, "source": sources[comp.name],
                                                           "type": FMU_TYPE})
        connectors = ET.SubElement(el, _q("ssd:Connectors"))
        for v in variables.values():
            if v.type not in SSV_TYPES:
                continue
            given = v.name in comp.start
            if v.causality == "output" or (v.causality == "input" and (comp.name, v.name) in connected_inputs):
                kind = v.causality
            elif v.causality == "parameter" and given:
                kind = "parameter"
            else:
                continue   # an unconnected input keeps its start value: a connector would let an importer zero it
            conn = ET.SubElement(connectors, _q("ssd:Connector"), {"name": v.name, "kind": kind})
            ET.SubElement(conn, _q(f"ssc:{SSV_TYPES[v.type]}"))
        values = [(k, SSV_TYPES[variables[k].type], _number(variables[k], v)) for k, v in comp.start.items()]
        if values:
            pb = ET.SubElement(ET.SubElement(el, _q("ssd:ParameterBindings")), _q("ssd:ParameterBinding"))
            _parameter_set(ET.SubElement(pb, _q("ssd:ParameterValues")), values)
        if comp.steps != 1:
            ann = ET.SubElement(ET.SubElement(el, _q("ssd:Annotations")), _q("ssc:Annotation"),
                                {"type": OSP_ANNOTATION})
            ET.SubElement(ann, _q("osp:StepSizeHint"), {"value": repr(comp.steps * system.step)})
    conns = ET.SubElement(sysel, _q("ssd:Connections"))
    for c in system.connections:
        ET.SubElement(conns, _q("ssd:Connection"), {"startElement": c.source, "startConnector": c.output,
                                                    "endElement": c.target, "endConnector": c.input})
    exp = ET.SubElement(root, _q("ssd:DefaultExperiment"), {"startTime": repr(system.start_time),
                                                            "stopTime": repr(system.stop_time)})
    ann = ET.SubElement(ET.SubElement(exp, _q("ssd:Annotations")), _q("ssc:Annotation"), {"type": OSP_ANNOTATION})
    # libcosim reads the step from osp:Algorithm/osp:FixedStepAlgorithm (and fails without it)
    ET.SubElement(ET.SubElement(ann, _q("osp:Algorithm")), _q("osp:FixedStepAlgorithm"),
                  {"baseStepSize": repr(system.step)})
    ann = ET.SubElement(ET.SubElement(root, _q("ssd:Annotations")), _q("ssc:Annotation"), {"type": TELEOP_ANNOTATION})
    ET.SubElement(ann, _q("teleop:Scenario"), {"format": "json"}).text = jsonio.dumps(_scenario_annotation(system), indent=None)
    return root


def system_to_ssv(system: System) -> ET.Element:
    values = []
    for comp in system.components:
        variables = describe(comp.fmu)
        values += [(f"{comp.name}.{k}", SSV_TYPES[variables[k].type], _number(variables[k], v))
                   for k, v in comp.start.items()]
    root = ET.Element(_q("ssv:ParameterSet"), {"version": "1.0", "name": PARAMETER_SET})
    params = ET.SubElement(root, _q("ssv:Parameters"))
    for name, kind, value in values:
        p = ET.SubElement(params, _q("ssv:Parameter"), {"name": name})
        ET.SubElement(p, _q(f"ssv:{kind}"), {"value": _text(value, kind)})
    return root


def _xml(root: ET.Element) -> bytes:
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _validate(xml: bytes, schema: str, what: str) -> None:
    """Our own output against the SSP schema (fmpy ships it); a failure is a bug here."""
    from lxml import etree
    from fmpy.ssp.ssd import validate_tree
    try:
        validate_tree(etree.fromstring(xml), schema)
    except Exception as err:
        raise RuntimeError(f"the exported {what} does not validate against {schema}: {err}") from None


def export_ssp(system: System, out: Path) -> Path:
    """Write `system` as an SSP archive (`out` ending in .ssp) or as a folder; returns `out`.
    Raises InvalidSystem (every problem) for a system that does not fit its FMUs."""
    check_variables(system)
    if system.events:
        raise InvalidSystem([f"{e.where}: SSP 1.0 has no timed events (other tools would run the system without "
                             "them); export the system without its events" for e in system.events])
    out = Path(out)
    files: dict[Path, str] = {}
    sources = {}
    for comp in system.components:
        arc = files.setdefault(comp.fmu, f"resources/{comp.fmu.name}")
        if list(files.values()).count(arc) > 1:
            raise InvalidSystem([f"two different FMUs named {comp.fmu.name}: {comp.fmu} and "
                                 f"{next(p for p, a in files.items() if a == arc and p != comp.fmu)}"])
        sources[comp.name] = arc
    ssd = _xml(system_to_ssd(system, sources))
    ssv = _xml(system_to_ssv(system))
    _validate(ssd, "SystemStructureDescription.xsd", SSD_NAME)
    _validate(ssv, "SystemStructureParameterValues.xsd", f"{PARAMETER_SET}.ssv")
    if out.suffix.lower() == ".ssp":
        out.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr(SSD_NAME, ssd)
            z.writestr(f"resources/{PARAMETER_SET}.ssv", ssv)
            for path, arc in files.items():
                z.write(path, arc, compress_type=zipfile.ZIP_STORED)   # an FMU is a zip already
    else:
        (out / "resources").mkdir(parents=True, exist_ok=True)
        (out / SSD_NAME).write_bytes(ssd)
        (out / "resources" / f"{PARAMETER_SET}.ssv").write_bytes(ssv)
        for path, arc in files.items():
            shutil.copyfile(path, out / arc)
    return out


# -- load ----------------------------------------------------------------------------------------
_extracted: list[str] = []


@atexit.register
def _clean_up() -> None:
    for folder in _extracted:
        shutil.rmtree(folder, ignore_errors=True)


def _ssd_file(path: Path) -> Path:
    if path.is_dir():
        ssd = path / SSD_NAME
        if not ssd.is_file():
            raise InvalidSystem([f"{path}: a folder without {SSD_NAME} (expected an SSP folder)"])
        return ssd
    if not path.is_file():
        raise InvalidSystem([f"SSP file {path} does not exist"])
    if path.suffix.lower() == ".ssd":
        return path
    try:
        with zipfile.ZipFile(path) as z:
            if SSD_NAME not in z.namelist():
                raise InvalidSystem([f"{path}: the archive has no {SSD_NAME} at its top level "
                                     f"(it has: {', '.join(z.namelist()[:8]) or 'nothing'})"])
            folder = tempfile.mkdtemp(prefix="teleop-ssp-")
            _extracted.append(folder)
            z.extractall(folder)
    except zipfile.BadZipFile as err:
        raise InvalidSystem([f"{path}: not an SSP archive (a zip file): {err}"]) from None
    return Path(folder) / SSD_NAME


def _source_path(base: Path, source: str) -> Path:
    uri = urlparse(source)
    if uri.scheme == "file":
        return Path(unquote(uri.path))
    if uri.scheme and len(uri.scheme) > 1:
        raise ValueError(f"source = {source!r}: only relative paths and file: URIs are supported")
    return (base / unquote(source)).resolve()


def _parse(path: Path, problems: list[str], what: str) -> ET.Element | None:
    try:
        return ET.parse(path).getroot()
    except FileNotFoundError:
        problems.append(f"{what}: {path} does not exist")
    except ET.ParseError as err:
        problems.append(f"{what}: {path} is not well-formed XML: {err}")
    return None


def _parameter_values(pset: ET.Element, where: str, problems: list[str]) -> dict[str, object]:
    values = {}
    for p in pset.findall("ssv:Parameters/ssv:Parameter", NS):
        name = p.get("name")
        typed = next(iter(p), None)
        kind = typed.tag.rpartition("}")[2] if typed is not None else None
        text = typed.get("value") if typed is not None else None
        try:
            if kind == "Real":
                values[name] = float(text)
            elif kind == "Integer":
                values[name] = int(text)
            elif kind == "Boolean":
                if text not in ("true", "false", "1", "0"):
                    raise ValueError
                values[name] = text in ("true", "1")
            elif kind in ("String", "Enumeration"):     # an Enumeration's value: its item's name
                values[name] = text
            else:
                problems.append(f"{where}: parameter {name!r} is of type {kind}: expected Real, Integer, Boolean, "
                                "String or Enumeration")
        except (TypeError, ValueError):
            problems.append(f"{where}: parameter {name!r} = {text!r}: not a valid {kind} value")
    return values


def _bindings(element: ET.Element, base: Path, where: str, problems: list[str]) -> dict[str, object]:
    """Every parameter value bound to `element`, in document order (later bindings win)."""
    values: dict[str, object] = {}
    for i, b in enumerate(element.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS)):
        at = f"{where}: ParameterBinding {i + 1}"
        if b.find("ssd:ParameterMapping", NS) is not None:
            problems.append(f"{at}: parameter mappings are not supported")
        kind = b.get("type", "application/x-ssp-parameter-set")
        if kind != "application/x-ssp-parameter-set":
            problems.append(f"{at}: type {kind!r}: expected application/x-ssp-parameter-set")
            continue
        prefix = b.get("prefix", "")
        if b.get("source"):
            try:
                ssv = _source_path(base, b.get("source"))
            except ValueError as err:
                problems.append(f"{at}: {err}")
                continue
            root = _parse(ssv, problems, at)
            if root is None:
                continue
            if root.tag != _q("ssv:ParameterSet"):
                problems.append(f"{at}: {ssv} is not an ssv:ParameterSet")
                continue
            sets = [root]
        else:
            sets = b.findall("ssd:ParameterValues/ssv:ParameterSet", NS)
        for pset in sets:
            values.update({prefix + k: v for k, v in _parameter_values(pset, at, problems).items()})
    return values


def _osp(element: ET.Element | None, tag: str) -> list[ET.Element]:
    if element is None:
        return []
    found = []
    for ann in element.findall("ssd:Annotations/ssc:Annotation", NS):
        if ann.get("type") == OSP_ANNOTATION:
            found += ann.findall(f".//osp:{tag}", NS)
    return found


def load_ssp(path: Path) -> tuple[dict, list[str]]:
    """Scenario data (as orchestrator.scenario.load_file returns) from an SSP system, and the
    problems found; a file that cannot be read at all raises InvalidSystem."""
    path = Path(path).resolve()
    ssd_path = _ssd_file(path)
    base = ssd_path.parent
    problems: list[str] = []
    root = _ssd_root(ssd_path, problems)
    system = root.find("ssd:System", NS)
    if system is None:
        raise InvalidSystem(problems + [f"{ssd_path}: no ssd:System element"])
    data: dict = {"system": {"source": str(path), "fmu_dir": str(base),
                             "description": system.get("description") or root.get("name") or ""},
                  "components": {}, "connections": [], "labels": {}}
    declared = _components(system, base, data, problems)
    _connections(system, declared, data, problems)
    _experiment(root, data, problems)
    data = _annotations(root, path, data, problems)
    if "record" not in data:   # a system we did not write: record every output it declares
        data["record"] = {"variables": [f"{inst}.{c}" for inst, conns in declared.items()
                                        for c, kind in conns.items() if kind == "output"]}
    return data, problems


def _ssd_root(ssd_path: Path, problems: list[str]):
    """The SSD's root element, checked against the SSP 1.0 schema (a deviation is a problem, a
    file that is not an SSD raises InvalidSystem)."""
    root = _parse(ssd_path, problems, "SSP")
    if root is None:
        raise InvalidSystem(problems)
    if root.tag != _q("ssd:SystemStructureDescription"):
        raise InvalidSystem([f"{ssd_path}: root element {root.tag!r}: expected ssd:SystemStructureDescription "
                             f"({NS['ssd']})"])
    try:
        from lxml import etree
        from fmpy.ssp.ssd import validate_tree
        validate_tree(etree.parse(str(ssd_path)).getroot(), "SystemStructureDescription.xsd")
    except Exception as err:
        problems.append(f"{ssd_path.name} does not follow the SSP 1.0 schema: {err}")
    return root


def _components(system, base: Path, data: dict, problems: list[str]) -> dict[str, dict[str, str]]:
    """The FMU components into data["components"] with their start values (their own bindings
    first, then the system's "instance.variable" ones); -> each one's declared connectors."""
    declared: dict[str, dict[str, str]] = {}
    starts: dict[str, dict] = {}
    for el in system.findall("ssd:Elements/*", NS):
        tag = el.tag.rpartition("}")[2]
        name = el.get("name")
        if tag != "Component":
            problems.append(f"element {name!r}: ssd:{tag} is not supported (only FMU components in one system)")
            continue
        kind = el.get("type", FMU_TYPE)
        if kind != FMU_TYPE:
            problems.append(f"component {name!r}: type {kind!r}: expected {FMU_TYPE}")
            continue
        try:
            fmu = _source_path(base, el.get("source", ""))
        except ValueError as err:
            problems.append(f"component {name!r}: {err}")
            continue
        if name in data["components"]:
            problems.append(f"component {name!r} is defined twice")
        spec = {"fmu": str(fmu)}
        hints = [h.get("value") for h in _osp(el, "StepSizeHint")]
        if hints:
            spec["step_size_hint"] = hints[-1]
        data["components"][name] = spec
        declared[name] = {c.get("name"): c.get("kind") for c in el.findall("ssd:Connectors/ssd:Connector", NS)}
        starts[name] = _bindings(el, base, f"component {name!r}", problems)
    system_values = _bindings(system, base, "system", problems)
    for dotted, value in system_values.items():
        inst, dot, var = dotted.partition(".")
        if not dot or inst not in data["components"]:
            problems.append(f"system parameter {dotted!r}: expected 'instance.variable' of a component "
                            f"({', '.join(data['components']) or 'none'})")
            continue
        starts[inst] = {**{var: value}, **starts[inst]} if var not in starts[inst] else starts[inst]
    for name, values in starts.items():
        if values:
            data["components"][name]["start"] = values
    return declared


def _connections(system, declared: dict, data: dict, problems: list[str]) -> None:
    """The component-to-component connections into data["connections"]."""
    for i, c in enumerate(system.findall("ssd:Connections/ssd:Connection", NS)):
        ends = [c.get(k) for k in ("startElement", "startConnector", "endElement", "endConnector")]
        where = f"connection {i + 1} ({ends[0]}.{ends[1]} -> {ends[2]}.{ends[3]})"
        if ends[0] is None or ends[2] is None:
            problems.append(f"{where}: connections to the system's own connectors are not supported")
            continue
        if list(c):
            problems.append(f"{where}: {c[0].tag.rpartition('}')[2]} on a connection is not supported")
        for inst, conn in ((ends[0], ends[1]), (ends[2], ends[3])):
            if inst in declared and conn not in declared[inst]:
                problems.append(f"{where}: component {inst!r} declares no connector {conn!r} "
                                f"(connectors: {', '.join(declared[inst]) or 'none'})")
        data["connections"].append({"from": f"{ends[0]}.{ends[1]}", "to": f"{ends[2]}.{ends[3]}", "delay": 0.0})


def _experiment(root, data: dict, problems: list[str]) -> None:
    """DefaultExperiment's start and stop times and OSP's fixed base step into data["system"]."""
    exp = root.find("ssd:DefaultExperiment", NS)
    if exp is None:
        return
    for attr, key in (("startTime", "start_time"), ("stopTime", "stop_time")):
        if exp.get(attr) is not None:
            try:
                data["system"][key] = float(exp.get(attr))
            except ValueError:
                problems.append(f"DefaultExperiment {attr} = {exp.get(attr)!r}: expected a number of seconds")
    steps = [a.get("baseStepSize") for a in _osp(exp, "FixedStepAlgorithm")]
    if steps:
        try:
            data["system"]["step"] = float(steps[-1])
        except (TypeError, ValueError):
            problems.append(f"osp:FixedStepAlgorithm baseStepSize = {steps[-1]!r}: expected a number of seconds")


def _annotations(root, path: Path, data: dict, problems: list[str]) -> dict:
    """data with this project's scenario annotation merged in (what an SSD has no place for)."""
    for ann in root.findall("ssd:Annotations/ssc:Annotation", NS):
        if ann.get("type") == TELEOP_ANNOTATION:
            node = ann.find("teleop:Scenario", NS)
            try:
                extra = json.loads(node.text if node is not None else "")
            except (TypeError, ValueError) as err:
                problems.append(f"annotation {TELEOP_ANNOTATION}: not valid JSON: {err}")
                continue
            known = {k: v for k, v in extra.get("components", {}).items() if k in data["components"]}
            extra["components"] = known
            data = merge(data, extra)
            data["system"]["source"] = str(path)
    return data


def resolve_step_hints(data: dict, problems: list[str]) -> dict:
    """Components' osp:StepSizeHint (seconds) as whole multiples of the base step."""
    step = data.get("system", {}).get("step")
    for name, spec in data.get("components", {}).items():
        hint = spec.pop("step_size_hint", None)
        if hint is None:
            continue
        try:
            hint = float(hint)
        except ValueError:
            problems.append(f"component {name!r}: osp:StepSizeHint value = {hint!r}: expected a number of seconds")
            continue
        if not isinstance(step, float) or step <= 0:
            continue   # the missing base step is reported on its own
        n = whole_multiple(hint, step)
        if n is None or n < 1:
            problems.append(f"component {name!r}: osp:StepSizeHint {hint!r} s is not a whole multiple of the base "
                            f"step {step!r} s")
        else:
            spec["steps"] = n
    return data
