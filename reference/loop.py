"""A teleoperation System as a pure-Python discrete-time system, with the co-simulation's
discretisation exactly: its state is a flat float vector and one round is a map x_{k+1} = Phi_k(x_k).

What the master does (orchestrator/master.py), done here on the pure models of the components
(reference/models.py: the same parameters as their FMUs, the same functions as inside them):

- time t_k = t0 + k h from the integer round counter, a component's step starting at
  t0 + first h with length n h (n: its communication step in base steps), the same floating-point
  operations as the master and the FMU adapters (fmus/fmisupport/), so the loop reproduces the
  co-simulation to rounding;
- Gauss-Seidel: the components in the system's order; a component with step n is due at round k
  when (k + 1) % n == 0, steps over [t_{k+1-n}, t_{k+1}] and publishes into row k + 1; an input
  from a component earlier in the order reads row k + 1 - lag, from a later one row k - lag.
  Jacobi: due when k % n == 0, every input reads row k - lag, the outputs of a component with
  n > 1 are pending for n - 1 rounds. Components not due hold their outputs. Initialization runs
  in the order, each component seeing the outputs published so far (0 for the others), and the
  rows before t0 hold the initial outputs;
- connection delays are lags of whole base steps (delay / h): delay lines, i.e. shift registers.
  This covers the links between the parts of a two-site law and to and from a central controller
  at either site. Network models (`Connection.channel` not None: jitter, loss, ...) and Channel
  FMUs (`delays_via = "fmu"`) are refused (UnsupportedSystem).

Components by instance name: master and slave (plant.robot, RK4 inside the step: `advance`),
operator and environment (plant.interaction), and the law's parts (controllers/registry.py, built
with reference.models.parts_of): "controller" (a central law, or the local part of a two-site
law) and "controller_remote". A plant steps from its own published q, q' (as its FMU does).

**The state.** x_k holds, at the start of round k (i.e. after row k is published):
  - the internal states of the controller parts, flattened (a part's state is any nesting of
    dataclasses, tuples and lists with float leaves; ints, bools, strings and None are constants
    of its structure), and under Jacobi the pending outputs of components with n > 1;
  - for every output column that some round still has to read from row k or earlier (a "history
    column"), its values in rows k, k-1, ..., k-a (a = the largest lag - fresh of its readers; 0
    for a plant's q, q' and for the outputs of a component that can be held).
  `names` labels every entry ("controller.xc[0]:w_m", "slave.q@-3": slave.q of row k - 3).
Time enters only through k (the exogenous profiles, and which components are due), so
x_{k+1} = Phi_k(x_k) with Phi_k periodic in k once the profiles are (reference/linear.py).

**A round as a small core map.** Round k only reads a few entries of x_k: the internal states and
the entries (c, j) its due components read (`reads(phase)`); it writes the internal states and
row k + 1 of the history columns; everything else is a shift. `core(phase, k, u)` is that map
(u: internal states, then the entries read, in the phase's layout), on floats or, for Jacobians
of many rounds at once, on numpy arrays (`array_math`).
"""
from __future__ import annotations

import contextlib
import math
import sys
import threading
import types
from dataclasses import dataclass, fields, is_dataclass

import numpy as np

from orchestrator.system import System, whole_multiple
from plant.interaction import interaction_force
from plant.robot import advance
from reference import models

PLANTS = ("master", "slave")
CONTACTS = ("operator", "environment")


class UnsupportedSystem(Exception):
    """A System the pure loop does not model (network models, Channel FMUs, unknown components)."""


# -- part states as flat vectors ---------------------------------------------------------------
def _is_leaf(value) -> bool:
    return isinstance(value, (float, np.floating, np.ndarray)) and not isinstance(value, bool)


def flatten(obj) -> tuple[list, tuple]:
    """(leaves, structure) of a part's state: float leaves in depth-first order."""
    leaves: list = []

    def walk(o):
        if _is_leaf(o):
            leaves.append(o)
            return ("leaf",)
        if isinstance(o, tuple) and hasattr(type(o), "_fields"):    # a named tuple: a record
            return ("record", type(o), tuple((name, walk(v)) for name, v in zip(o._fields, o)))
        if isinstance(o, tuple):
            return ("tuple", tuple(walk(v) for v in o))
        if isinstance(o, list):
            return ("list", tuple(walk(v) for v in o))
        if is_dataclass(o) and not isinstance(o, type):
            return ("record", type(o), tuple((f.name, walk(getattr(o, f.name))) for f in fields(o)))
        if o is None or isinstance(o, (bool, int, str)):
            return ("const", o)
        raise UnsupportedSystem(f"a controller part's state holds a {type(o).__name__}: expected dataclasses, "
                                "(named) tuples, lists, floats, ints, bools, strings or None")

    return leaves, walk(obj)


def unflatten(structure: tuple, leaves) -> object:
    it = iter(leaves)

    def build(s):
        kind = s[0]
        if kind == "leaf":
            return next(it)
        if kind == "tuple":
            return tuple(build(v) for v in s[1])
        if kind == "list":
            return [build(v) for v in s[1]]
        if kind == "record":
            return s[1](**{name: build(v) for name, v in s[2]})
        return s[1]

    return build(structure)


def leaf_paths(structure: tuple, prefix: str = "") -> list[str]:
    """The path of every leaf of a state's structure ("xc[0]", "forcing[1]"), in leaf order."""
    kind = structure[0]
    if kind == "leaf":
        return [prefix or "value"]
    if kind in ("tuple", "list"):
        return [p for i, child in enumerate(structure[1]) for p in leaf_paths(child, f"{prefix}[{i}]")]
    if kind == "record":
        return [p for name, child in structure[2] for p in leaf_paths(child, f"{prefix}.{name}" if prefix else name)]
    return []


def compile_structure(structure: tuple):
    """(flat, check, build): fast flatten, structure check and unflatten for one structure,
    generated as Python expressions (a part's state is flattened at every sample)."""
    names: dict[str, object] = {}
    count = 0

    def const(value) -> str:
        key = f"_c{len(names)}"
        names[key] = value
        return key

    def walk(s, expr):
        nonlocal count
        kind = s[0]
        if kind == "leaf":
            count += 1
            return [expr], [f"_leaf({expr})"], f"v[{count - 1}]"
        if kind in ("tuple", "list"):
            flat, checks, parts = [], [f"type({expr}) is {kind}", f"len({expr}) == {len(s[1])}"], []
            for i, child in enumerate(s[1]):
                f, c, b = walk(child, f"{expr}[{i}]")
                flat += f
                checks += c
                parts.append(b)
            inner = ", ".join(parts)
            return flat, checks, f"({inner},)" if kind == "tuple" else f"[{inner}]"
        if kind == "record":
            cls = const(s[1])
            flat, checks, parts = [], [f"type({expr}) is {cls}"], []
            for name, child in s[2]:
                f, c, b = walk(child, f"{expr}.{name}")
                flat += f
                checks += c
                parts.append(f"{name}={b}")
            return flat, checks, f"{cls}({', '.join(parts)})"
        value = const(s[1])
        return [], [f"({expr} is {value} or {expr} == {value})"], value

    flat, checks, build = walk(structure, "s")
    names["_leaf"] = _is_leaf
    env = dict(names)
    flat_fn = eval(f"lambda s: [{', '.join(flat)}]", env)
    check_fn = eval(f"lambda s: {' and '.join(checks) or 'True'}", env)
    build_fn = eval(f"lambda v: {build}", env)
    return flat_fn, check_fn, build_fn


# -- the components' pure models, stepped as their FMUs step them --------------------------------
def _vectorised(profile_fn):
    """A profile s(t) for an array of times: called on the array when it takes one (under
    array_math: plant.profiles' own math is numpy's then), else once per time."""
    takes_arrays = [True]

    def on_array(t):
        if not isinstance(t, np.ndarray):
            return profile_fn(t)
        if takes_arrays[0]:
            try:
                value = profile_fn(t)
                return np.broadcast_to(np.asarray(value, dtype=float), t.shape)
            except (TypeError, ValueError):       # a branch on t: one call per time
                takes_arrays[0] = False
        flat = np.fromiter(map(profile_fn, t.ravel().tolist()), dtype=float, count=t.size)
        return flat.reshape(t.shape)

    return on_array


class _Plant:
    """plant.robot inside the step, as fmus/fmisupport/plant_fmu.py: outputs q, qd, x, xd, d."""

    outputs = ("q", "qd", "x", "xd", "d")
    inputs = ("tau", "f_ext")
    own = ("q", "qd")          # it steps from its own published outputs

    def __init__(self, robot: models.Robot):
        self.p, self.q0, self.qd0, self.h_int = robot.params, robot.q0, robot.qd0, robot.h_int
        self.d_scalar = robot.disturbance.value
        self.d_array = _vectorised(robot.disturbance.value)
        self.d = self.d_scalar

    def use_arrays(self, on: bool) -> None:
        self.d = self.d_array if on else self.d_scalar

    def _publish(self, t, q, qd):
        l = self.p.l
        return [q, qd, l * q, l * qd, self.d(t)]

    def start(self, t, inputs):
        return [], self._publish(t, self.q0, self.qd0)

    def step(self, t, dt, state, own, inputs):
        q, qd = advance(self.p, self.d, t, own[0], own[1], inputs[0], inputs[1], dt, self.h_int)
        return state, self._publish(t + dt, q, qd)


class _Contact:
    """plant.interaction, as fmus/fmisupport/contact_fmu.py: outputs f, f_r, f_r_dot."""

    outputs = ("f", "f_r", "f_r_dot")
    inputs = ("x", "xd")
    own = ()

    def __init__(self, contact: models.Contact):
        self.p = contact.params
        self.scalar = (contact.force.value, contact.force.derivative)
        self.array = (_vectorised(contact.force.value), _vectorised(contact.force.derivative))
        self.value, self.derivative = self.scalar

    def use_arrays(self, on: bool) -> None:
        self.value, self.derivative = self.array if on else self.scalar

    def _publish(self, t, inputs):
        f_r, f_r_dot = self.value(t), self.derivative(t)
        return [interaction_force(self.p, f_r, inputs[0], inputs[1]), f_r, f_r_dot]

    def start(self, t, inputs):
        return [], self._publish(t, inputs)

    def step(self, t, dt, state, own, inputs):
        return state, self._publish(t + dt, inputs)


def _numbers(outputs) -> list:
    """A part's outputs with its Boolean and Integer ones as floats (Reals pass as they are: floats,
    or arrays in the vectorised evaluation)."""
    return [float(y) if isinstance(y, (bool, int, np.bool_, np.integer)) else y for y in outputs]


class _Part:
    """A controller part (controllers/parts.py), as fmus/fmisupport/controller_fmu.py."""

    own = ()

    def __init__(self, part, part_cls, name: str):
        bad = [p.name for p in part_cls.inputs if p.type != "Real"]
        if bad:
            raise UnsupportedSystem(f"{name}: inputs {', '.join(bad)} are not Real (the loop's state is a float vector)")
        self.part, self.name = part, name
        self.inputs = tuple(p.name for p in part_cls.inputs)
        self.outputs = tuple(p.name for p in part_cls.outputs)
        self.structure = None

    def use_arrays(self, on: bool) -> None:
        pass

    def _flat(self, state):
        if self.structure is None:
            leaves, self.structure = flatten(state)
            self._flatten, self._check, self._build = compile_structure(self.structure)
            return leaves
        if not self._check(state):
            raise UnsupportedSystem(f"{self.name}: the structure of the part's state changes from step to step "
                                    f"(a state must keep its shape to be a vector): {flatten(state)[1]} after "
                                    f"{self.structure}")
        return self._flatten(state)

    def start(self, t, inputs):
        state, outputs = self.part.start(tuple(inputs))
        return self._flat(state), _numbers(outputs)

    def step(self, t, dt, state, own, inputs):
        state, outputs = self.part.step(self._build(state), tuple(inputs), dt)
        return self._flat(state), _numbers(outputs)


# -- numpy arrays through the scalar models ----------------------------------------------------
_ARRAY_MATH = types.SimpleNamespace(**{k: getattr(math, k) for k in dir(math) if not k.startswith("_")})
for _name in ("sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "exp", "expm1", "log",
              "log1p", "log10", "log2", "sqrt", "hypot", "fabs", "copysign", "isfinite", "isnan", "isinf"):
    setattr(_ARRAY_MATH, _name, getattr(np, {"fabs": "abs", "asin": "arcsin", "acos": "arccos", "atan": "arctan",
                                             "atan2": "arctan2"}.get(_name, _name)))
MODEL_LOCK = threading.RLock()


def model_namespaces(roots) -> list[dict]:
    """The module namespaces of plant/ and controllers/ that the objects `roots` (functions,
    classes, instances) reach through their code's globals: where `math` is looked up."""
    seen: dict[int, dict] = {}
    todo = list(roots)
    visited: set[int] = set()
    while todo:
        obj = todo.pop()
        if id(obj) in visited:
            continue
        visited.add(id(obj))
        namespaces = []
        if isinstance(obj, dict) and "__name__" in obj:          # a module's namespace
            namespaces.append(obj)
        elif isinstance(obj, types.FunctionType):
            namespaces.append(obj.__globals__)
        elif isinstance(obj, type):
            module = sys.modules.get(obj.__module__)
            if module is not None:
                namespaces.append(vars(module))
            todo += [v for v in vars(obj).values() if isinstance(v, (types.FunctionType, classmethod, staticmethod))]
            todo += [v.__func__ for v in vars(obj).values() if isinstance(v, (classmethod, staticmethod))]
        elif isinstance(obj, types.MethodType):
            todo.append(obj.__func__)
        elif hasattr(obj, "__dict__") and not isinstance(obj, types.ModuleType):
            todo.append(type(obj))
            todo += list(vars(obj).values())
        for ns in namespaces:
            name = ns.get("__name__", "")
            if name.split(".")[0] not in ("plant", "controllers") or id(ns) in seen:
                continue
            seen[id(ns)] = ns
            todo += [v for v in ns.values() if isinstance(v, (types.FunctionType, type))
                     and getattr(v, "__module__", "").split(".")[0] in ("plant", "controllers")]
            todo += [vars(v) for v in ns.values() if isinstance(v, types.ModuleType)
                     and v.__name__.split(".")[0] in ("plant", "controllers")]
    return list(seen.values())


@contextlib.contextmanager
def array_math(namespaces=None):
    """The model modules (plant.*, controllers.*; `namespaces`: those a loop's models reach, else
    every such module in sys.modules) with `math` pointed at numpy's ufuncs, so that their
    functions take arrays: every round and perturbation of a Jacobian at once. Process-wide while
    it lasts (MODEL_LOCK keeps the loops of this module out meanwhile): use processes, not
    threads, to run loops side by side. A model that cannot take arrays raises (a branch on a
    state, math.floor of a state, ...): the caller falls back to floats."""
    with MODEL_LOCK:
        if namespaces is None:
            namespaces = [vars(m) for name, m in list(sys.modules.items())
                          if name.split(".")[0] in ("plant", "controllers") and m is not None]
        patched = [ns for ns in namespaces if ns.get("math") is math]
        for ns in patched:
            ns["math"] = _ARRAY_MATH
        try:
            yield
        finally:
            for ns in patched:
                ns["math"] = math


# -- the loop -------------------------------------------------------------------------------------
@dataclass
class _Comp:
    name: str
    model: object
    rate: int
    columns: range                       # its output columns
    inputs: list                         # per input: (column, offset) or ("const", value)
    own: list                            # columns it steps from (a plant's q, qd)
    n_state: int = 0                     # part state entries
    pending: bool = False                # Jacobi, rate > 1: outputs pending for rate - 1 rounds


class Loop:
    """The discrete-time loop of a System (see the module docstring)."""

    def __init__(self, system: System, teleop: models.Teleop | None = None):
        problems = []
        if system.channel_fmus:
            problems.append(f"delays carried by Channel FMUs ({', '.join(system.channel_fmus)}): configure the delays "
                            "on the connections (delays_via = 'connections', the default; the same results)")
        for c in system.connections:
            if c.channel is not None:
                problems.append(f"{c.label} has a network model ({type(c.channel).__name__}): the loop models "
                                "constant delays only")
        known = PLANTS + CONTACTS + ("controller", "controller_remote")
        unknown = [c.name for c in system.components if c.name not in known]
        if unknown:
            problems.append(f"components {', '.join(unknown)}: the loop knows {', '.join(known)}")
        if problems:
            raise UnsupportedSystem("the pure loop cannot model this system:\n" +
                                    "\n".join(f"  - {p}" for p in problems))
        self.system = system
        self.teleop = teleop or models.teleop(system)
        self.h, self.t0 = system.step, system.start_time
        self.coupling = system.coupling
        tm = self.teleop
        entry = tm.entry
        by_role = {entry.instance(role): (tm.parts[role], cls) for role, cls in entry.parts.items()}
        order = list(system.order)
        position = {n: i for i, n in enumerate(order)}
        self.comps: list[_Comp] = []
        self.columns: list[str] = []
        for name in order:
            comp = system.component(name)
            if name in PLANTS:
                model = _Plant(getattr(tm, name))
            elif name in CONTACTS:
                model = _Contact(getattr(tm, name))
            elif name in by_role:
                model = _Part(*by_role[name], name)
            else:
                raise UnsupportedSystem(f"{name}: no part of the law {tm.law_name} is called so")
            start = len(self.columns)
            self.columns += [f"{name}.{o}" for o in model.outputs]
            self.comps.append(_Comp(name, model, comp.steps, range(start, len(self.columns)), [], []))
        self.index = {c: i for i, c in enumerate(self.columns)}
        gs = self.coupling == "gauss-seidel"
        readers: dict[int, list[int]] = {}     # column -> lag - fresh of every reader
        for comp in self.comps:
            links = {c.input: c for c in system.connections if c.target == comp.name}
            for name in comp.model.inputs:
                link = links.get(name)
                if link is None:
                    comp.inputs.append(("const", float(system.component(comp.name).start.get(name, 0.0))))
                    continue
                lag = whole_multiple(link.delay, self.h)
                fresh = int(gs and position[link.source] < position[comp.name])
                col = self.index[f"{link.source}.{link.output}"]
                comp.inputs.append((col, fresh - lag))
                readers.setdefault(col, []).append(lag - fresh)
            for name in comp.model.own:
                col = self.index[f"{comp.name}.{name}"]
                comp.own.append(col)
                readers.setdefault(col, []).append(0)
            comp.pending = not gs and comp.rate > 1
        owner = {col: comp for comp in self.comps for col in comp.columns}
        # history columns and their depth a: rows k .. k - a are state at the start of round k
        self.age = {}
        for col, ages in sorted(readers.items()):
            a = max(ages)
            if owner[col].rate > 1:
                a = max(a, 0)           # held: row k + 1 copies row k
            if a >= 0:
                self.age[col] = a
        self.live = sorted(readers)
        self.period = math.lcm(*(c.rate for c in self.comps))   # the due pattern repeats with it
        self._layout()
        self._phases = [self._phase(p) for p in range(self.period)]
        self._rounds = [self._compile(p) for p in range(self.period)]
        self._initial = None
        self._namespaces = None

    # -- layout of the state vector ----------------------------------------------------------
    def _layout(self) -> None:
        names, self.internal = [], []
        for comp in self.comps:
            if isinstance(comp.model, _Part):
                state, _ = comp.model.start(self.t0, [0.0] * len(comp.model.inputs))
                comp.n_state = len(state)
                paths = leaf_paths(comp.model.structure)
                # a continuous law names its states (xc), a part its leading ones
                law = getattr(comp.model.part, "law", None)
                labelled, root = (law, "xc") if law is not None else (comp.model.part, "")
                labels = getattr(labelled, "state_names", ())
                leading = [f"{root}[{i}]" for i in range(len(labels))]
                if labels and paths[:len(labels)] == leading:
                    paths = [f"{p}:{n}" for p, n in zip(leading, labels)] + paths[len(labels):]
                names += [f"{comp.name}.{p}" for p in paths]
            if comp.pending:
                names += [f"{comp.name}.pending.{o}" for o in comp.model.outputs]
        self.n_internal = len(names)
        self.history = list(self.age)                 # history columns, in column order
        self.base = {}
        for col in self.history:
            self.base[col] = len(names)
            names += [f"{self.columns[col]}@{-j}" if j else self.columns[col] for j in range(self.age[col] + 1)]
        self.names = names
        self.size = len(names)
        # where each component's internal entries sit
        offset = 0
        self._internal_at = {}
        for comp in self.comps:
            n = comp.n_state + (len(comp.model.outputs) if comp.pending else 0)
            self._internal_at[comp.name] = offset
            offset += n

    def slot(self, column: str | int, j: int = 0) -> int:
        """Index in the state vector of a history column's value in row k - j."""
        col = self.index[column] if isinstance(column, str) else column
        if col not in self.age or not 0 <= j <= self.age[col]:
            raise KeyError(f"{self.columns[col]}@{-j} is not part of the state")
        return self.base[col] + j

    def due(self, comp: _Comp, k: int) -> bool:
        return (k + (1 if self.coupling == "gauss-seidel" else 0)) % comp.rate == 0

    def _phase(self, p: int) -> dict:
        """What round k with k % period == p reads and does (k = p stands for all of them)."""
        reads: list[tuple[int, int]] = []
        where: dict[tuple[int, int], int] = {}

        def need(col, j):
            key = (col, j)
            if key not in where:
                where[key] = self.n_internal + len(reads)
                reads.append(key)
            return where[key]

        plan = []
        gs = self.coupling == "gauss-seidel"
        for comp in self.comps:
            due = self.due(comp, p)
            at = self._internal_at[comp.name]
            arrive = comp.pending and (p + 1) % comp.rate == 0    # pending outputs published now
            if due:
                src = []
                for item in comp.inputs:
                    if item[0] == "const":
                        src.append((2, item[1]))
                    elif item[1] > 0:
                        src.append((1, item[0]))             # row k + 1, published earlier this round
                    else:
                        src.append((0, need(item[0], -item[1])))
                own = [need(col, 0) for col in comp.own]
                first = p + 1 - comp.rate if gs else p
                plan.append(("step", comp, at, src, own, first - p, comp.pending and not arrive))
            else:
                plan.append(("hold", comp, at, None, None, 0, False))
            if not due or comp.pending:
                # row k + 1 holds row k (or, arriving, the pending outputs)
                for col in comp.columns:
                    if col in self.age:
                        need(col, 0)
            if arrive and not due:
                plan[-1] = ("arrive", comp, at, None, None, 0, False)
        writes = [self.base[col] for col in self.history]
        return {"reads": reads, "where": where, "plan": plan, "writes": writes,
                "u_slots": list(range(self.n_internal)) + [self.base[c] + j for c, j in reads]}

    def reads(self, phase: int) -> list[tuple[int, int]]:
        """The history entries (column, j: row k - j) round k reads, k % period == phase."""
        return self._phases[phase]["reads"]

    def u_slots(self, phase: int) -> list[int]:
        """The state entries u is made of in `phase` (indices into the state vector)."""
        return self._phases[phase]["u_slots"]

    @contextlib.contextmanager
    def arrays(self):
        """The rounds on numpy arrays: array_math on the namespaces the models reach, and the
        exogenous profiles vectorised."""
        if self._namespaces is None:
            self._namespaces = model_namespaces([advance, interaction_force] + [c.model for c in self.comps])
        with array_math(self._namespaces):
            for comp in self.comps:
                comp.model.use_arrays(True)
            try:
                yield
            finally:
                for comp in self.comps:
                    comp.model.use_arrays(False)

    # -- one round ------------------------------------------------------------------------------
    def _compile(self, phase: int):
        """The round of `phase` as one generated Python function f(k, u, row) -> v: the plan of
        _phase written out with its indices as constants (the loop's inner loop: an interpreter
        of the plan costs more than the models themselves at small steps)."""
        ph = self._phases[phase]
        where = ph["where"]
        env = {"t0": self.t0, "h": self.h}
        lines = ["def round_(k, u, row):"]
        internal = []
        for i, (kind, comp, at, src, own, shift, to_pending) in enumerate(ph["plan"]):
            n, width = comp.n_state, len(comp.columns)
            a, b = comp.columns.start, comp.columns.stop
            held = [f"row[{col}] = u[{where[(col, 0)]}]" for col in comp.columns
                    if col in self.age and (kind == "hold" or to_pending)]
            state = f"s{i}"
            lines.append(f"    # {comp.name}: {kind}")
            if kind == "step":
                env[f"step{i}"] = comp.model.step
                env[f"dt{i}"] = comp.rate * self.h
                inputs = ", ".join(f"u[{j}]" if s_ == 0 else f"row[{j}]" if s_ == 1 else repr(float(j))
                                   for s_, j in src)
                own_ = ", ".join(f"u[{j}]" for j in own)
                lines.append(f"    {state}, o{i} = step{i}(t0 + (k + {shift}) * h, dt{i}, u[{at}:{at + n}], "
                             f"[{own_}], [{inputs}])")
                if to_pending:
                    lines += [f"    {line}" for line in held]
                    internal += [f"*{state}", f"*o{i}"]
                else:
                    lines.append(f"    row[{a}:{b}] = o{i}")
                    internal.append(f"*{state}")
            elif kind == "arrive":
                lines.append(f"    row[{a}:{b}] = u[{at + n}:{at + n + width}]")
                internal.append(f"*u[{at}:{at + n}]")
                if comp.pending:
                    internal.append(f"*u[{at + n}:{at + n + width}]")
            else:
                lines += [f"    {line}" for line in held]
                size = n + (width if comp.pending else 0)
                if size:
                    internal.append(f"*u[{at}:{at + size}]")
        out = internal + [f"row[{col}]" for col in self.history]
        lines.append(f"    return [{', '.join(out)}]")
        exec("\n".join(lines), env)
        fn = env["round_"]
        fn.source = "\n".join(lines)
        return fn

    def core(self, phase: int, k, u, row: list | None = None):
        """Round k (k % period == phase) on u = internal states + the entries read (the phase's
        layout): returns (v, row) with v = the new internal states + row k + 1 of the history
        columns, and row (a list of every column; give row k to keep the columns nothing
        computes this round, e.g. a held component's outputs that are not state) filled with row
        k + 1. Floats, or numpy arrays under array_math."""
        if row is None:
            row = [None] * len(self.columns)
        return self._rounds[phase](k, u, row), row

    # -- the state: initial, as a vector, one step -----------------------------------------------
    def initial(self) -> np.ndarray:
        """x_0: the parts' start states, rows before t0 holding the initial outputs (master.initialize)."""
        if self._initial is None:
            with MODEL_LOCK:
                row = [0.0] * len(self.columns)
                internal = []
                for comp in self.comps:
                    inputs = [row[item[0]] if item[0] != "const" else item[1] for item in comp.inputs]
                    state, outputs = comp.model.start(self.t0, inputs)
                    internal += list(state)
                    if comp.pending:
                        internal += list(outputs)
                    for col, value in zip(comp.columns, outputs):
                        row[col] = float(value)
            x = np.array(internal + [row[col] for col in self.history for _ in range(self.age[col] + 1)], dtype=float)
            self._initial = (x, row)
        return self._initial[0].copy()

    def initial_row(self) -> list:
        self.initial()
        return list(self._initial[1])

    def step(self, k: int, x: np.ndarray) -> np.ndarray:
        """Phi_k: the state after round k."""
        return self.run(k, x, 1).x

    def run(self, k0: int, x0: np.ndarray, rounds: int, record: tuple[str, ...] = (), every: int = 1,
            observe=None, row0: list | None = None) -> "Run":
        """`rounds` rounds from state x0 at round k0. `record`: columns to keep (row values every
        `every` rounds, starting with row k0); observe(k, u, v) after each round (for Jacobians).
        A non-finite value (or a model error on one, e.g. cos(inf)) stops the run: `diverged`."""
        x0 = np.asarray(x0, dtype=float)
        internal = [float(v) for v in x0[:self.n_internal]]
        rings, pos, size = {}, {}, {}
        for col in self.history:
            a, b = self.age[col], self.base[col]
            # ring[(pos - j) % size] = row k - j, pos = 0 at the start
            rings[col] = [float(x0[b + (-i) % (a + 1)]) for i in range(a + 1)]
            pos[col], size[col] = 0, a + 1
        rec = [self.index[c] for c in record]
        kept = []
        row_prev = list(row0) if row0 is not None else [math.nan] * len(self.columns)
        for col in self.history:
            row_prev[col] = rings[col][0]
        if rec:
            kept.append([row_prev[c] for c in rec])
        period, n_int, history, rounds_ = self.period, self.n_internal, self.history, self._rounds
        diverged, k = False, k0
        # a runaway state overflows numpy scalars on its way to the non-finite check below
        with MODEL_LOCK, np.errstate(all="ignore"):
            for k in range(k0, k0 + rounds):
                ph = self._phases[k % period]
                u = internal + [rings[c][(pos[c] - j) % size[c]] for c, j in ph["reads"]]
                row = list(row_prev)
                try:
                    v = rounds_[k % period](k, u, row)
                except (ArithmeticError, ValueError):
                    diverged = True
                    break
                if not all(map(math.isfinite, v)):
                    diverged = True
                    break
                internal = v[:n_int]
                for i, c in enumerate(history):
                    p = (pos[c] + 1) % size[c]
                    pos[c] = p
                    rings[c][p] = v[n_int + i]
                if observe is not None:
                    observe(k, u, v)
                row_prev = row
                if rec and (k + 1 - k0) % every == 0:
                    kept.append([row[c] for c in rec])
            else:
                k = k0 + rounds
        x = np.array(internal + [rings[c][(pos[c] - j) % size[c]] for c in history for j in range(size[c])])
        series = np.array(kept, dtype=float).reshape(len(kept), len(rec))
        return Run(k, x, row_prev, diverged, {name: series[:, i] for i, name in enumerate(record)})

    # -- convenience: a whole run, as the co-simulation's results --------------------------------
    def simulate(self, t_end: float | None = None, record: tuple[str, ...] | None = None) -> dict:
        """From t0 to t_end (default: the system's stop time): time, the recorded columns (default:
        the system's recorded variables the loop has), the system's derived signals, and
        `diverged`: a non-finite value, or a recorded variable beyond the scenario's divergence
        limits (the series then end with that row, as the co-simulation's results do)."""
        t_end = self.system.stop_time if t_end is None else t_end
        rounds = whole_multiple(t_end - self.t0, self.h)
        if rounds is None:
            raise ValueError(f"t_end = {t_end!r}: expected a whole number of steps of {self.h!r} s")
        refs = {ref for terms in self.system.signals.values() for ref in terms}
        wanted = list(record) if record is not None else [r for r in self.system.record if r in self.index]
        wanted += [r for r in sorted(refs) if r not in wanted and r in self.index]
        run = self.run(0, self.initial(), rounds, tuple(wanted), row0=self.initial_row())
        series = dict(run.series)
        diverged = run.diverged
        # the scenario's divergence limits on the recorded variables, as the Recorder applies them:
        # the series end with the first row beyond one
        system = self.system
        limited = [r for r in wanted if r in system.record]
        if limited and wanted:
            limits = np.array([system.divergence_limits.get(r, system.divergence_limit) for r in limited])
            values = np.column_stack([series[r] for r in limited])
            bad = ~(np.abs(values) <= limits)
            if bad.any():
                stop = int(np.argmax(bad.any(axis=1))) + 1
                series = {k: v[:stop] for k, v in series.items()}
                diverged = True
        out = {"time": self.t0 + np.arange(len(series[wanted[0]])) * self.h if wanted else np.zeros(0)}
        out.update(series)
        for name, terms in system.signals.items():
            if all(ref in series for ref in terms):
                out[name] = sum(coef * series[ref] for ref, coef in terms.items())
        out["diverged"] = diverged
        return out


@dataclass
class Run:
    k: int                  # the round reached (the state is x_k)
    x: np.ndarray
    row: list               # row k, every column (nan where nothing computed it)
    diverged: bool
    series: dict


def simulate(system: System, t_end: float | None = None, record: tuple[str, ...] | None = None) -> dict:
    """The loop of `system` from its start time to t_end: the co-simulation's results, in memory."""
    return Loop(system).simulate(t_end, record)
