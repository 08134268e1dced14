"""The linearised discrete-time loop: spectral radius of the co-simulation around its steady state.

With a fixed step the co-simulation is a discrete-time system x_{k+1} = Phi_k(x_k)
(reference/loop.py: plant and controller states, and the delay lines as shift registers). Once
the exogenous inputs are constant or periodic, Phi_k repeats with a period of N_g rounds and the
steady state is a fixed point of the N_g-round map Phi^(N_g) = Phi_{k+N_g-1} o ... o Phi_k:

- constant inputs (Case I): an equilibrium; N_g = the due pattern's period (the least common
  multiple of the components' steps, in base steps), so N_g h is the controller's sampling period;
- periodic inputs of period P (Case II after settle_after = 4.5 s, P = 2 s): a periodic orbit;
  N_g h = P_g, the grid period: the smallest multiple of P that is also a multiple of every
  sampling period (P itself when they divide it).

Its monodromy matrix M = dPhi^(N_g)/dx (the product of the rounds' Jacobians along the steady
state) has the Floquet multipliers as eigenvalues, and the loop is locally stable iff the spectral
radius rho_g = max |z| < 1. Reported per forcing period P: rho = rho_g^(P / P_g) (for constant
inputs P is the case's period, 1 s in Case I: any unit serves, this one makes rho comparable with
the simulation's contraction factor per period, studies/stability.py), the decay rate
ln(rho) / P [1/s], and per base step rho_g^(1 / N_g).

**Jacobians.** Only the plants and the controllers are nonlinear; the delay lines are exact shift
registers. Each round is a small core map (Loop.core: u = the internal states and the few history
entries it reads -> the new internal states and row k + 1), so the Jacobian of a round is
n_v x n_u (about 10-20 each) and the lifted one is that plus a shift. Core Jacobians by central
differences with the step ETA * the entry's scale (its largest magnitude in the guess, over one
forcing period from it and in the sweeps; at most SCALE_RUN_CAP times its largest magnitude over
the first eighth of that period, so that a loop running away does not inflate it; at least
SCALE_FLOOR of the largest scale).
For every round of a sweep at once: the nominal trajectory is run on floats, then all its rounds
and all 2 n_u + 1 perturbations go through the same generated round on numpy arrays
(Loop.arrays), one call per group of phases with the same code, CHUNK_ROUNDS rounds of all
shooting segments together. If the models do not take arrays, the rounds are perturbed one by
one on floats (`jacobian = "scalar"`). The unperturbed array evaluation must reproduce the float
run to CHECK_TOLERANCE of the entry's size (the larger of its scale and sum_j |J_ij| scale_j: an
entry that is a small difference of large terms, as NDOB's forcing, differs by numpy's cos
against math's in proportion to those terms): the check is reported. The product along a segment is
taken by pairs of whole Jacobians (batched) for states up to TREE_SIZE entries, else by updating
only the rows a round writes, the history rows kept as rings (a shift costs nothing); the
segments' products are multiplied normalised (log scale kept), so growth beyond the floats
(rho ~ 1e36 per period at the top of a bracket) is still a number.

**The steady state** is found by Newton shooting with the monodromy matrices, on segments of
SEGMENT = P / 4 (multiple shooting: the unknowns are the states at the segments' starts, the
residuals the mismatches between a segment's end and the next one's start, cyclically over N_g;
one segment with constant inputs), so that unstable orbits, whose neighbours run away within a
grid period, are found as well as lightly damped ones. A step that does not lower the largest
relative mismatch is halved; if Newton does not converge, the segments are shortened (by 4, twice).
The guess is the system's initial state placed at the first periodic round ("rest", default),
or the state reached by simulating up to there ("settle"). Rest, not settle, because a steady
state need not be unique: in Case II with OCC sampled at 17 ms the simulation from t = 0 has
run away by t = 4.5 s onto a large, strongly attracting periodic orbit (|q'| up to 8 rad/s,
forces of kN; rho = 0.085 per 2 s around it) while the operating point - the orbit the stable
neighbours have - is unstable (rho = 9357 per 2 s); from rest Newton finds the latter. The
residual is max_i |mismatch_i| / scale_i (scale: the entry's largest magnitude seen); the
multipliers are those of the product of the segments' monodromy matrices at the last iterate,
whose residual is reported (TOLERANCE = 1e-6: rho moves by ~1e-9 between residuals 1e-6 and
1e-12 in Case II OCC at 12 and 16 ms). A loop so unstable that Newton cannot bring the segments
together even with the shortest ones is reported as not converged (`converged`), with the
multipliers of its best iterate. With constant inputs the fixed point is checked to be an
equilibrium: every round of the N_g leaves it in place (`equilibrium_deviation`, same scale).

**Autonomous entries.** A part may carry constants in its state (MSSMC holds x~_X(0), x~_X'(0),
x~_F'(0), with a forcing that is always 0), and a delay line may carry an exogenous signal
(f_re' to a remote site): entries that the plants' states never reach through the dependency
graph of a round (which entry changes, bitwise, when another is perturbed, in every phase).
Nothing else feeds them, so M is block-triangular and its spectrum is the loop's plus theirs;
the held constants' multipliers are exactly 1 and are not dynamics (moving such a constant moves
the steady state, it does not grow). rho is the loop's; `autonomous` names the others and
`autonomous_rho` is their spectral radius (`stable` also asks it to be <= 1 + NEUTRAL). The
Newton solve keeps them in place.

**Readout entries.** The other way round: entries the plants reach that never lead back to a
plant state (a two-site law's energy port: the energy that has passed it, E_{k+1} = E_k + P_k h,
multiplier 1, and its held power, multiplier 0). They are functions of the loop's trajectory, not
dynamics of it (E grows by the energy of a period along a periodic orbit: it has no fixed point),
so they are left out of rho, of the Newton unknowns and of the residuals; `readouts` names them.
A law whose energy does act on the loop (a passivity controller's dissipation) has none: its
energy then leads back to the plants and belongs to the loop.

**Use.** `analyse(system, period, settle_after)` -> Analysis (rho, rate, multipliers with their
frequencies, residuals, times); `for_case(case, controller, **configure options)` reads period and
settle_after from the case file. The frequency of a multiplier z over P_g is arg(z) / (2 pi P_g),
known only modulo 1 / P_g (the grid's own aliasing).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from reference.loop import MODEL_LOCK, Loop, UnsupportedSystem

ETA = 1e-6                 # central-difference step, relative to the entry's scale
SCALE_FLOOR = 1e-6         # of the largest scale: the smallest scale an entry is given
SCALE_RUN_CAP = 1e3        # an entry's scale: at most this times its magnitude early in the run from the guess
CHECK_TOLERANCE = 1e-9     # array evaluation vs the float run, relative to the scale
TOLERANCE = 1e-6           # Newton: relative residual (rho moves by ~1e-9 at 1e-6: Case II OCC 12, 16 ms)
MAX_ITERATIONS = 12
MAX_GRID_MULTIPLE = 64     # as studies/stability.py: grid periods beyond 64 P are not looked for
NEUTRAL = 1e-6             # |z| within 1 +- NEUTRAL: a neutral (held) constant of an autonomous block
ARRAY_ELEMENTS = 400_000   # elements per array in one vectorised call (memory)
CHUNK_ROUNDS = 4000        # rounds per chunk of a sweep (memory of the recorded u, v)
REPORTED = 8               # multipliers reported
SEGMENT = 0.25             # shooting segment, in forcing periods (periodic inputs)
DENSE_SHOOTING = 4000      # unknowns up to which the multiple-shooting system is solved as a whole
TREE_SIZE = 32             # states up to this size: products of whole Jacobians; above: a ring of rows


class GridTooLong(ValueError):
    """The grid period is more than max_grid_multiple forcing periods."""


@dataclass
class Sweep:
    k0: int
    x0: np.ndarray
    x: np.ndarray               # state after the sweep
    monodromy: np.ndarray | None
    diverged: bool
    rounds: int
    check: float                # max deviation of the array evaluation from the float run / scale
    method: str                 # vectorised | scalar


class Tangent:
    """Jacobians of a Loop's rounds and their product along a run."""

    def __init__(self, loop: Loop, scales: np.ndarray, method: str = "auto"):
        if method not in ("auto", "vectorised", "scalar"):
            raise ValueError(f"method = {method!r}: expected auto, vectorised or scalar")
        self.loop, self.method = loop, method
        self.phase = []
        groups: dict[tuple, int] = {}
        for p in range(loop.period):
            reads = loop.reads(p)
            # phases whose rounds are the same code on the same entries are evaluated together
            key = (loop._rounds[p].source, tuple(reads))
            self.phase.append({
                "group": groups.setdefault(key, p),
                "slots": np.array(loop.u_slots(p), dtype=np.intp),
                "rb": np.array([loop.base[c] for c, _ in reads], dtype=np.intp),
                "rj": np.array([j for _, j in reads], dtype=np.intp),
                "rs": np.array([loop.age[c] + 1 for c, _ in reads], dtype=np.intp),
            })
        self.wb = np.array([loop.base[c] for c in loop.history], dtype=np.intp)
        self.ws = np.array([loop.age[c] + 1 for c in loop.history], dtype=np.intp)
        self.autonomous: list[int] | None = None
        self.readouts: list[int] = []
        self.dependency: np.ndarray | None = None
        self.scales = np.zeros(loop.size)
        self.cap = math.inf
        self.rescale(scales)

    def rescale(self, scales: np.ndarray) -> None:
        """The scales become the larger of theirs and `scales` (entry by entry); the difference
        steps follow (ETA times the scale, floored)."""
        loop, n_int = self.loop, self.loop.n_internal
        self.scales = np.maximum(self.scales, np.asarray(scales, dtype=float))
        # an entry that hardly moved (a velocity at an equilibrium) still gets a step that is not
        # lost in rounding: SCALE_FLOOR of the largest scale (whatever its unit), 1 if all are 0
        floor = SCALE_FLOOR * float(np.max(self.scales)) if np.max(self.scales) > 0 else 1.0
        self.positive_scales = np.maximum(self.scales, floor)
        step = self.positive_scales * ETA
        for ph in self.phase:
            ph["delta"] = step[ph["slots"]]
        self.vscale = np.concatenate([self.positive_scales[:n_int],
                                      [self.positive_scales[loop.base[c]] for c in loop.history]])

    def residual_weights(self) -> np.ndarray:
        """1 / scale per entry, 0 on the readouts: their steady state need not repeat (a port's
        energy grows by the energy of a period), and nothing of the loop depends on them."""
        weight = 1.0 / self.positive_scales
        weight[self.readouts] = 0.0
        return weight

    def _observed(self, vs: list) -> None:
        """Scales from the v of recorded rounds (each at most its `cap`: a run that runs away
        from the orbit says nothing about the scales near it)."""
        loop, n_int = self.loop, self.loop.n_internal
        peak = np.max(np.abs(np.asarray(vs, dtype=float)), axis=0)
        scales = np.zeros(loop.size)
        scales[:n_int] = peak[:n_int]
        for i, c in enumerate(loop.history):
            scales[loop.base[c]:loop.base[c] + loop.age[c] + 1] = peak[n_int + i]
        self.rescale(np.minimum(scales, self.cap))

    # -- the core Jacobians ---------------------------------------------------------------------
    def _vectorised(self, p: int, K: np.ndarray, U: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, float]:
        loop = self.loop
        T, n_u = U.shape
        n_v = V.shape[1]
        B = 2 * n_u + 1
        d = self.phase[p]["delta"]
        E = np.zeros((n_u, B))
        E[np.arange(n_u), 1 + 2 * np.arange(n_u)] = 1.0
        E[np.arange(n_u), 2 + 2 * np.arange(n_u)] = -1.0
        J = np.empty((T, n_v, n_u))
        worst = 0.0
        rows = max(1, ARRAY_ELEMENTS // B)
        fn = loop._rounds[p]
        # a perturbation that overflows gives a non-finite value: the check then fails and the
        # scalar evaluation decides
        with loop.arrays(), np.errstate(all="ignore"):
            for a in range(0, T, rows):
                b = min(T, a + rows)
                u = [U[a:b, i:i + 1] + d[i] * E[i] for i in range(n_u)]
                v = fn(K[a:b, None], u, [None] * len(loop.columns))
                uscale = self.positive_scales[self.phase[p]["slots"]]
                for r, value in enumerate(v):
                    arr = np.broadcast_to(np.asarray(value, dtype=float), (b - a, B))
                    J[a:b, r, :] = (arr[:, 1::2] - arr[:, 2::2]) / (2 * d)
                    # rounding differences (numpy's cos against math's) grow with the entry's
                    # sensitivity: an entry that is a small difference of large terms (NDOB's
                    # forcing) is compared with the size of what it is made of
                    size = np.maximum(self.vscale[r], np.abs(J[a:b, r, :]) @ uscale)
                    deviation = float(np.max(np.abs(arr[:, 0] - V[a:b, r]) / size))
                    worst = max(worst, deviation if math.isfinite(deviation) else math.inf)
        return J, worst

    def _scalar(self, p: int, K: np.ndarray, U: np.ndarray, n_v: int) -> np.ndarray:
        loop, d = self.loop, self.phase[p]["delta"]
        fn = loop._rounds[p]
        T, n_u = U.shape
        J = np.empty((T, n_v, n_u))
        cols = len(loop.columns)
        with MODEL_LOCK, np.errstate(all="ignore"):      # a runaway overflows quietly: nan decides
            for t in range(T):
                k, u = int(K[t]), [float(v) for v in U[t]]
                for i in range(n_u):
                    up, um = list(u), list(u)
                    up[i] += d[i]
                    um[i] -= d[i]
                    try:
                        J[t, :, i] = (np.array(fn(k, up, [None] * cols)) - np.array(fn(k, um, [None] * cols))) / (2 * d[i])
                    except (ArithmeticError, ValueError):   # a state beyond the models (sin(inf)): runaway
                        J[t, :, i] = math.nan
        return J

    def jacobians(self, p: int, K: np.ndarray, U: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, float, str]:
        """Core Jacobians (T x n_v x n_u) of the rounds K, all of phase p's group, at their recorded
        u (U) and v (V); the check; the method used."""
        if self.method in ("auto", "vectorised"):
            try:
                J, worst = self._vectorised(p, K, U, V)
                if worst <= CHECK_TOLERANCE:
                    return J, worst, "vectorised"
                if self.method == "vectorised":
                    raise RuntimeError(f"the array evaluation deviates from the float run by {worst:.2g} of the scale")
            except (TypeError, ValueError) as err:   # a model that does not take arrays
                if self.method == "vectorised":
                    raise RuntimeError(f"the models do not take arrays: {err}") from err
        return self._scalar(p, K, U, V.shape[1]), 0.0, "scalar"

    # -- the structure: what depends on what ------------------------------------------------------
    def dependencies(self, samples: dict[int, tuple[int, list]]) -> np.ndarray:
        """Which state entries each entry depends on over one round, for any round: a boolean
        N x N matrix D (D[i, j]: x_{k+1}[i] may depend on x_k[j]), from the core map of every
        phase perturbed entry by entry on floats (bitwise changes; two perturbations each, at the
        sample and at a point beside it), and the shifts. samples: phase -> (a round of that
        phase, its u)."""
        loop = self.loop
        N, n_int = loop.size, loop.n_internal
        D = np.zeros((N, N), dtype=bool)
        for c in loop.history:
            b = loop.base[c]
            for j in range(1, loop.age[c] + 1):
                D[b + j, b + j - 1] = True
        v_slots = list(range(n_int)) + [loop.base[c] for c in loop.history]
        cols = len(loop.columns)
        with MODEL_LOCK, np.errstate(all="ignore"):
            for p, (k, u) in samples.items():
                fn = loop._rounds[p]
                slots = loop.u_slots(p)
                sample = [float(v) for v in u]
                # from the sample and from a point beside it with every entry moved: a product of
                # entries that are all 0 in the sample (the power f_e_rx l q_m' at rest) shows there
                displaced = [v + (0.011 + 0.007 * (i % 3)) * self.positive_scales[slot]
                             for i, (v, slot) in enumerate(zip(sample, slots))]
                for base in (sample, displaced):
                    try:
                        v0 = fn(int(k), list(base), [None] * cols)
                    except (ArithmeticError, ValueError):
                        continue
                    for i, slot in enumerate(slots):
                        scale = self.positive_scales[slot]
                        for factor in (0.1, -0.037):
                            v = None
                            while v is None:
                                uu = list(base)
                                uu[i] += factor * scale
                                try:
                                    v = fn(int(k), uu, [None] * cols)
                                except (ArithmeticError, ValueError):   # too far for the models (cos(inf))
                                    if abs(factor) < 1e-9:
                                        v = [math.nan] * len(v0)         # depends, as far as we know
                                    factor /= 10
                            for r, (a, b) in enumerate(zip(v, v0)):
                                if a != b:
                                    D[v_slots[r], slot] = True
        return D

    def find_autonomous(self, samples) -> list[int]:
        """Entries whose evolution no plant state ever reaches (constants a part carries in its
        state, such as MSSMC's x~_X(0); exogenous signals in a delay line): the complement of what
        the plants' q, q' reach through the dependency graph. Nothing outside them feeds them, so
        they form a block of M of their own and M's spectrum is theirs plus the loop's. Also sets
        `readouts`: entries the plants reach that never lead back to them (an energy port's
        running energy and held power), the other block off the loop."""
        loop = self.loop
        D = self.dependency = self.dependencies(samples)
        plant_slots = [loop.base[c] for c in loop.history
                       if loop.columns[c] in ("master.q", "master.qd", "slave.q", "slave.qd")]
        reached = _closure(D, plant_slots)             # what the plants' states act on
        self.autonomous = [int(i) for i in np.nonzero(~reached)[0]]
        # readouts: reached, but no path leads from them back to a plant state
        feeds = _closure(D.T, plant_slots)             # what acts on the plants' states
        self.readouts = [int(i) for i in np.nonzero(reached & ~feeds)[0]]
        return self.autonomous

    def _lifted(self, K: np.ndarray, Js: list) -> np.ndarray:
        """The rounds' Jacobians of the whole state (T x N x N), from their core Jacobians."""
        loop = self.loop
        N, n_int, L = loop.size, loop.n_internal, loop.period
        T = len(K)
        out = np.zeros((T, N, N))
        for c in loop.history:
            b = loop.base[c]
            for j in range(1, loop.age[c] + 1):
                out[:, b + j, b + j - 1] = 1.0
        v_rows = np.array(list(range(n_int)) + [loop.base[c] for c in loop.history], dtype=np.intp)
        phases = K % L
        for p in np.unique(phases):
            idx = np.nonzero(phases == p)[0]
            slots = np.array(loop.u_slots(int(p)), dtype=np.intp)
            block = np.stack([Js[i] for i in idx])
            out[np.ix_(idx, v_rows, slots)] = block
        return out

    # -- a sweep: run, Jacobians, product ---------------------------------------------------------
    def sweep(self, k0: int, x0: np.ndarray, rounds: int, monodromy: bool = True) -> Sweep:
        """`rounds` rounds from x0 at round k0, with the monodromy matrix dx_{k0+rounds}/dx_{k0}."""
        return self.sweeps([(k0, x0, rounds)], monodromy)[0]

    def sweeps(self, segments: list, monodromy: bool = True) -> list[Sweep]:
        """sweep() of every segment (k0, x0, rounds); the Jacobians of all their rounds are
        evaluated together, CHUNK_ROUNDS at a time (fewer, larger array calls)."""
        small = self.loop.size <= TREE_SIZE
        state = [{"k0": k0, "x0": np.asarray(x0, dtype=float), "x": np.asarray(x0, dtype=float), "k": k0,
                  "end": k0 + rounds, "X": self._identity(small) if monodromy else None, "diverged": False}
                 for k0, x0, rounds in segments]
        totals = {"worst": 0.0, "method": "vectorised"}
        batch: list = []
        count = 0
        observed = []
        for si, st in enumerate(state):
            while st["k"] < st["end"]:
                n = min(CHUNK_ROUNDS, st["end"] - st["k"])
                ks, us, vs = [], [], []
                observe = (lambda kk, u, v: (ks.append(kk), us.append(u), vs.append(v))) if monodromy else None
                run = self.loop.run(st["k"], st["x"], n, observe=observe)
                if run.diverged:
                    st["diverged"] = True
                    break
                st["x"], st["k"] = run.x, run.k
                if vs:
                    observed.append(np.max(np.abs(np.asarray(vs, dtype=float)), axis=0))
                if monodromy:
                    batch.append((si, ks, us, vs))
                    count += n
                    if count >= CHUNK_ROUNDS:
                        self._multiply(batch, state, totals, small)
                        count = 0
        self._multiply(batch, state, totals, small)
        if observed:     # the scales for the next sweeps
            self._observed(observed)
        return [Sweep(st["k0"], st["x0"], st["x"],
                      self._in_order(st, small) if monodromy and not st["diverged"] else None, st["diverged"],
                      st["k"] - st["k0"], totals["worst"], totals["method"]) for st in state]

    def _identity(self, small: bool) -> np.ndarray:
        """The tangent a sweep starts from. Small: I (the rounds' lifted Jacobians multiplied
        out). Large (long delay lines): X's rows in ring order, the row of entry (c, j) at offset
        m = k - k0 being base_c + (m - j) % size_c, so that a shift costs nothing."""
        loop = self.loop
        N, n_int = loop.size, loop.n_internal
        if small:
            return np.eye(N)
        X = np.zeros((N, N))
        X[np.arange(n_int), np.arange(n_int)] = 1.0
        for c in loop.history:
            b, size = loop.base[c], loop.age[c] + 1
            for j in range(size):
                X[b + (-j) % size, b + j] = 1.0
        return X

    def _multiply(self, batch: list, state: list, totals: dict, small: bool) -> None:
        """The Jacobians of the batch's rounds (segment index, rounds, inputs, outputs), evaluated
        together by group, multiplied into their segments' tangents; the batch is emptied."""
        if not batch:
            return
        L, n_int = self.loop.period, self.loop.n_internal
        K = np.array([kk for _, ks, _, _ in batch for kk in ks], dtype=np.int64)
        us = [u for _, _, part, _ in batch for u in part]
        vs = [v for _, _, _, part in batch for v in part]
        group = np.array([self.phase[p]["group"] for p in range(L)])[K % L]
        if self.autonomous is None:
            first = {int(K[i] % L): i for i in range(len(K) - 1, -1, -1)}
            self.find_autonomous({p: (int(K[i]), us[i]) for p, i in first.items()})
        Js = [None] * len(K)
        for g in np.unique(group):
            idx = np.nonzero(group == g)[0]
            J, w, how = self.jacobians(int(g), K[idx], np.array([us[i] for i in idx], dtype=float),
                                       np.array([vs[i] for i in idx], dtype=float))
            totals["worst"] = max(totals["worst"], w)
            if how == "scalar":
                totals["method"] = "scalar"
            for i, t in enumerate(idx):
                Js[t] = J[i]
        at = 0
        for si, ks, _, _ in batch:
            st, part, Kp = state[si], Js[at:at + len(ks)], K[at:at + len(ks)]
            at += len(ks)
            if small:
                st["X"] = _product(self._lifted(Kp, part)) @ st["X"]
                continue
            X, m = st["X"], Kp - st["k0"]
            for t in range(len(ks)):
                ph = self.phase[int(Kp[t]) % L]
                rows = np.concatenate([np.arange(n_int), ph["rb"] + (m[t] - ph["rj"]) % ph["rs"]])
                new = part[t] @ X[rows]
                X[:n_int] = new[:n_int]
                X[self.wb + (m[t] + 1) % self.ws] = new[n_int:]
        batch.clear()

    def _in_order(self, st: dict, small: bool) -> np.ndarray:
        """A segment's monodromy with its rows back in the state's order (large: from the ring)."""
        if small:
            return st["X"]
        loop = self.loop
        X, m = st["X"], st["k"] - st["k0"]
        M = np.empty_like(X)
        M[:loop.n_internal] = X[:loop.n_internal]
        for c in loop.history:
            b, size = loop.base[c], loop.age[c] + 1
            for j in range(size):
                M[b + j] = X[b + (m - j) % size]
        return M


def _closure(D: np.ndarray, start: list) -> np.ndarray:
    """The entries reachable from `start` along D (D[i, j]: i depends on j), `start` included."""
    seen = np.zeros(len(D), dtype=bool)
    seen[start] = True
    frontier = list(start)
    while frontier:
        new = np.nonzero(D[:, frontier.pop()] & ~seen)[0]
        seen[new] = True
        frontier += [int(i) for i in new]
    return seen


def _product(J: np.ndarray) -> np.ndarray:
    """J[T-1] @ ... @ J[0], by pairs (batched matrix products)."""
    while len(J) > 1:
        odd = J[-1] if len(J) % 2 else None
        J = J[1:len(J) - (len(J) % 2):2] @ J[0:len(J) - (len(J) % 2):2]
        if odd is not None:
            J = np.concatenate([J, odd[None]])
    return J[0]


# -- the analysis ---------------------------------------------------------------------------------
@dataclass
class Multiplier:
    z: complex                  # over the grid period P_g (inf beyond the floats)
    modulus_per_period: float   # |z|^(P / P_g)
    frequency_hz: float         # arg(z) / (2 pi P_g), modulo 1 / P_g
    log_modulus: float          # ln |z|
    z_normalised: complex       # z / e^(the monodromy's log scale)


@dataclass
class Analysis:
    kind: str                    # "equilibrium" | "periodic orbit"
    period: float                # P [s]: the unit of rho
    grid_period: float           # P_g [s]
    grid_rounds: int             # N_g
    rho: float                   # spectral radius per P
    rho_grid: float              # per P_g
    rho_step: float              # per base step
    rate: float                  # ln(rho) / P [1/s]
    multipliers: list            # the REPORTED largest of the loop, as Multiplier
    residual: float              # of the fixed point the multipliers are computed at
    residuals: list              # per iteration
    iterations: int
    converged: bool
    equilibrium_deviation: float | None
    autonomous: list             # names of the autonomous entries
    autonomous_rho: float        # their spectral radius per P (1: held constants)
    readouts: list               # names of the readout entries (outside the loop and its residuals)
    state_size: int
    start_round: int
    jacobian: str                # vectorised | scalar
    jacobian_check: float
    times: dict                  # wall time [s]: settle, newton, spectrum, total; cpu: process time [s]
    segments: int = 1            # shooting segments of the last attempt
    x: np.ndarray = field(repr=False, default=None)
    monodromy: np.ndarray = field(repr=False, default=None)   # normalised: the true one is it e^log_scale
    log_scale: float = 0.0

    @property
    def stable(self) -> bool:
        return self.rho < 1.0 and self.autonomous_rho <= 1.0 + NEUTRAL

    @property
    def margin(self) -> float:
        """1 - rho (per P): positive when stable."""
        return 1.0 - self.rho

    def summary(self) -> str:
        z = self.multipliers[0] if self.multipliers else None
        dom = (f"dominant |z| = {z.modulus_per_period:.6g} per {self.period:g} s at {z.frequency_hz:.4g} Hz "
               f"(mod {1 / self.grid_period:.4g} Hz)") if z else "no multipliers"
        return (f"{self.kind}: rho = {self.rho:.6g} per {self.period:g} s (rate {self.rate:.4g} 1/s, "
                f"{self.rho_step:.9f} per step), {dom}; grid {self.grid_period:g} s = {self.grid_rounds} rounds, "
                f"residual {self.residual:.1e} after {self.iterations} iteration(s)"
                f"{'' if self.converged else ' (not converged)'}, N = {self.state_size}, "
                f"{self.times['total']:.2f} s ({self.times.get('cpu', math.nan):.2f} s CPU)")


def check_linearisable(loop: Loop) -> None:
    """UnsupportedSystem if a part declares that the linearisation does not apply to it (its
    `not_linearisable` reason: no steady state, or no derivative there)."""
    for comp in loop.comps:
        reason = getattr(getattr(comp.model, "part", None), "not_linearisable", "")
        if reason:
            raise UnsupportedSystem(f"{comp.name}: the linearised loop does not apply: {reason}")


def constant_inputs(loop: Loop) -> bool:
    """Every exogenous profile of the system is a constant."""
    tm = loop.teleop
    return all(p.kind == "constant" for p in (tm.master.disturbance, tm.slave.disturbance, tm.operator.force,
                                              tm.environment.force))


def grid_rounds(loop: Loop, period: float, constant: bool, max_grid_multiple: int = MAX_GRID_MULTIPLE) -> int:
    """N_g: rounds after which the one-step maps repeat (constant inputs: the due pattern's period;
    periodic: the least common multiple of P / h and the due pattern's period)."""
    if constant:
        return loop.period
    n_p = round(period / loop.h)
    if abs(n_p * loop.h - period) > 1e-9 * period:
        raise ValueError(f"period {period!r} s is not a whole number of steps of {loop.h!r} s")
    n_g = math.lcm(n_p, loop.period)
    if n_g // n_p > max_grid_multiple:
        raise GridTooLong(f"the grid period is {n_g // n_p} forcing periods ({n_g * loop.h:g} s: sampling every "
                          f"{loop.period} steps of {loop.h:g} s against P = {period:g} s), more than "
                          f"max_grid_multiple = {max_grid_multiple}")
    return n_g


def _starting_point(loop: Loop, guess, k_s: int, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Newton's starting state (`analyse`'s `guess`) and the entries' scales: their largest
    magnitude in the guess and in every run from it (the settling run, or one forcing period from
    the guess), which set the difference steps and the residual."""
    h, n_int = loop.h, loop.n_internal
    x = loop.initial()
    peaks = np.abs(np.concatenate([x[:n_int], [x[loop.base[c]] for c in loop.history]]))

    def watch(k, u, v):
        np.maximum(peaks, np.abs(v), out=peaks)

    if isinstance(guess, str) and guess == "settle":
        start = loop.run(0, x, k_s, observe=watch)
        if start.diverged:
            raise RuntimeError(f"the loop diverged before the steady state (round {start.k}, t = {start.k * h:g} s)")
        return start.x, peaks
    if isinstance(guess, str) and guess != "rest":
        raise ValueError(f"guess = {guess!r}: expected 'rest', 'settle' or a state vector")
    if not isinstance(guess, str):
        x = np.asarray(guess, dtype=float)
        if x.shape != (loop.size,):
            raise ValueError(f"guess: a state of {x.shape} entries, the loop's has {loop.size}")
    # one forcing period from the guess; an entry's scale is at most SCALE_RUN_CAP times its
    # largest magnitude over the first eighth of it, so that a loop running away from the orbit
    # does not inflate the scales
    rounds, early = round(period / h), None

    def watch_early(k, u, v):
        nonlocal early
        np.maximum(peaks, np.abs(v), out=peaks)
        if early is None and k - k_s + 1 >= max(1, rounds // 8):
            early = peaks.copy()

    loop.run(k_s, x, rounds, observe=watch_early)
    if early is None:                   # the run blew up in its first eighth
        early = peaks.copy()
    floor = SCALE_FLOOR * float(np.max(early)) if np.max(early) > 0 else 1.0
    np.minimum(peaks, SCALE_RUN_CAP * np.maximum(early, floor), out=peaks)
    return x, peaks


def _shoot_refined(loop: Loop, tangent, x, guess, k_s: int, n_g: int, period: float, constant: bool,
                   segment: float | None, tol: float, max_iterations: int) -> tuple[dict, list]:
    """Multiple shooting on the N_g-round map, with shorter segments (a quarter each time, three
    tries) when it does not converge. -> (the last try's result, every residual)."""
    residuals = []
    for refine in range(3 if not constant and segment else 1):
        seg = segment / 4 ** refine if segment else None
        seg_rounds = n_g if constant or not seg else max(1, min(n_g, round(seg * period / loop.h)))
        lengths = [seg_rounds] * (n_g // seg_rounds) + ([n_g % seg_rounds] if n_g % seg_rounds else [])
        starts = [k_s + sum(lengths[:i]) for i in range(len(lengths))]
        shot = _shoot(loop, tangent, starts, lengths, _segment_guesses(loop, x, starts, lengths, guess), tol,
                      max_iterations)
        residuals += shot["residuals"]
        if shot["converged"]:
            break
    if shot["best"] is None:
        raise RuntimeError(f"the loop diverged within a shooting segment from t = {shot['diverged_at'] * loop.h:g} s")
    return shot, residuals


def _monodromy(sweeps) -> tuple[np.ndarray, float]:
    """The product of the segments' monodromies, normalised as it goes: (M, log_scale) with the
    true product M e^log_scale."""
    if not all(np.all(np.isfinite(sw.monodromy)) for sw in sweeps):
        raise RuntimeError("the loop diverged: its Jacobians overflow along the best iterate")
    M, log_scale = np.eye(len(sweeps[0].monodromy)), 0.0
    for sw in sweeps:
        M = sw.monodromy @ M
        top = float(np.max(np.abs(M)))
        if top > 0 and math.isfinite(top):
            M, log_scale = M / top, log_scale + math.log(top)
    return M, log_scale


def _log_modulus(value, log_scale: float) -> float:
    """ln |z| of a multiplier of the normalised monodromy, its scale added back."""
    return math.log(abs(value)) + log_scale if abs(value) > 0 else -math.inf


def _power(log_value: float) -> float:
    return math.exp(min(log_value, 700.0)) if log_value < 700 else math.inf


def _multipliers(z, log_scale: float, per: float, p_g: float) -> list:
    """The REPORTED largest multipliers of the spectrum z (sorted by modulus, of the normalised
    monodromy), a complex pair once (its positive frequency)."""
    shown = []
    for value in z:
        if len(shown) >= REPORTED:
            break
        if value.imag < 0 and any(abs(m.z_normalised - value.conjugate()) <= 1e-9 * max(1.0, abs(value))
                                  for m in shown):
            continue
        lm = _log_modulus(value, log_scale)
        shown.append(Multiplier(complex(value) * _power(log_scale), _power(per * lm),
                                float(np.angle(value)) / (2 * math.pi * p_g), lm, complex(value)))
    return shown


def analyse(system, period: float, settle_after: float = 0.0, tol: float = TOLERANCE,
            max_iterations: int = MAX_ITERATIONS, max_grid_multiple: int = MAX_GRID_MULTIPLE,
            method: str = "auto", guess="rest", segment: float | None = SEGMENT,
            loop: Loop | None = None) -> Analysis:
    """Linearise the co-simulation of `system` around its steady state (module docstring):
    `period` P of the inputs once they are periodic (the unit of rho; any with constant inputs),
    from `settle_after` on. `guess`: where Newton starts, "rest" (the system's initial state, placed
    at the first periodic round), "settle" (the state reached by simulating up to there), or a
    state vector (for every shooting segment). `segment`: the length of a shooting segment, in
    forcing periods (None: one segment over the whole grid period)."""
    started, cpu = time.perf_counter(), time.process_time()
    loop = loop or Loop(system)
    check_linearisable(loop)
    constant = constant_inputs(loop)
    n_g = grid_rounds(loop, period, constant, max_grid_multiple)
    h = loop.h
    if constant:
        k_s = round(settle_after / h)
    else:
        k_s = math.floor(settle_after / h + 1e-9) + 1   # every input periodic from this round on
    n_int = loop.n_internal
    x, peaks = _starting_point(loop, guess, k_s, period)
    t_settle = time.perf_counter() - started
    scales = np.empty(loop.size)
    scales[:n_int] = peaks[:n_int]
    for i, c in enumerate(loop.history):
        scales[loop.base[c]:loop.base[c] + loop.age[c] + 1] = peaks[n_int + i]
    tangent = Tangent(loop, scales, method)
    tangent.cap = SCALE_RUN_CAP * tangent.positive_scales     # for the sweeps' own peaks, entry by entry
    shot, residuals = _shoot_refined(loop, tangent, x, guess, k_s, n_g, period, constant, segment, tol,
                                     max_iterations)
    rel, sweeps, ys, _ = shot["best"]
    segments = len(sweeps)
    converged, it, weight = shot["converged"], len(residuals), tangent.residual_weights()
    x_star = ys[0]
    M, log_scale = _monodromy(sweeps)
    t_newton = time.perf_counter() - started - t_settle
    deviation = None
    if constant:
        deviation, xx = 0.0, x_star
        for k in range(k_s, k_s + n_g):
            xx = loop.run(k, xx, 1).x
            deviation = max(deviation, float(np.max(np.abs(xx - x_star) * weight)))
    # the spectrum: the loop's block, and the autonomous block
    t0 = time.perf_counter()
    auto = tangent.autonomous
    loop_part = [i for i in range(loop.size) if i not in set(auto) | set(tangent.readouts)]
    z = np.linalg.eigvals(M[np.ix_(loop_part, loop_part)]) if loop_part else np.zeros(0, dtype=complex)
    z_auto = np.linalg.eigvals(M[np.ix_(auto, auto)]) if auto else np.zeros(0, dtype=complex)
    t_eig = time.perf_counter() - t0
    z = z[np.argsort(-np.abs(z))]
    p_g = n_g * h
    per = period / p_g

    log_rho_grid = _log_modulus(z[0], log_scale) if len(z) else -math.inf
    rho_grid, rho = _power(log_rho_grid), _power(per * log_rho_grid)
    shown = _multipliers(z, log_scale, per, p_g)
    total = time.perf_counter() - started
    return Analysis("equilibrium" if constant else "periodic orbit", period, p_g, n_g, rho, rho_grid,
                    _power(log_rho_grid / n_g), log_rho_grid / p_g, shown, rel, residuals,
                    it, converged, deviation, [loop.names[i] for i in auto],
                    _power(per * _log_modulus(np.max(np.abs(z_auto)), log_scale)) if len(z_auto) else 0.0,
                    [loop.names[i] for i in tangent.readouts], loop.size, k_s,
                    "scalar" if any(sw.method == "scalar" for sw in sweeps) else "vectorised",
                    max(sw.check for sw in sweeps), {"settle": round(t_settle, 3), "newton": round(t_newton, 3),
                                  "spectrum": round(t_eig, 3), "total": round(total, 3),
                                  "cpu": round(time.process_time() - cpu, 3)}, segments, x_star, M, log_scale)


def _shoot(loop: Loop, tangent: Tangent, starts: list, lengths: list, ys: list, tol: float,
           max_iterations: int) -> dict:
    """Newton on the segments' states until the largest relative mismatch is <= tol; a step that
    does not lower it is halved (from the best iterate, up to 4 times). Every sweep updates the
    scales (the largest magnitude of every entry seen)."""
    S = len(lengths)
    out = {"residuals": [], "best": None, "converged": False, "diverged_at": None}
    halvings = 0
    for _ in range(max_iterations):
        sweeps = tangent.sweeps(list(zip(starts, ys, lengths)))
        diverged = [i for i, sw in enumerate(sweeps) if sw.diverged]
        weight = tangent.residual_weights()
        F = None if diverged else [sw.x - ys[(i + 1) % S] for i, sw in enumerate(sweeps)]
        rel = math.inf if diverged else max(float(np.max(np.abs(f) * weight)) for f in F)
        out["residuals"].append(rel)
        best = out["best"]
        if best is not None and not rel < best[0]:
            if halvings >= 4:
                break
            halvings += 1                      # the residual grew: a shorter step from the best iterate
            ys = [y + 0.5 ** halvings * d for y, d in zip(best[2], best[3])]
            continue
        if diverged:
            out["diverged_at"] = starts[diverged[0]]
            break
        steps = [np.zeros(loop.size) for _ in range(S)]
        if rel > tol:
            steps = _newton_steps([sw.monodromy for sw in sweeps], F, tangent.autonomous + tangent.readouts)
        out["best"], halvings = (rel, sweeps, ys, steps), 0
        if rel <= tol:
            out["converged"] = True
            break
        ys = [y + d for y, d in zip(ys, steps)]
    return out


def _segment_guesses(loop: Loop, x: np.ndarray, starts: list, lengths: list, guess) -> list:
    """The state at the start of every shooting segment: x for every segment ("rest", or a given
    state), or ("settle") the simulation from x continued through the segments (x itself where it
    blows up)."""
    if not (isinstance(guess, str) and guess == "settle"):
        return [np.array(x, dtype=float) for _ in starts]
    ys, y = [], np.array(x, dtype=float)
    for k, n in zip(starts, lengths):
        ys.append(y)
        run = loop.run(k, y, n)
        y = run.x if not run.diverged else np.array(x, dtype=float)
    return ys


def _newton_steps(Js: list, F: list, fixed: list) -> list:
    """Newton steps of multiple shooting: J_i dy_i - dy_{i+1} = -F_i (cyclic, i < S), the entries
    `fixed` held (dy = 0 there). Solved as one system when small, else condensed onto dy_0:
    (I - M) dy_0 = c with M = J_{S-1}...J_0, c the F's carried through, then forward."""
    S, N = len(Js), len(F[0])
    free = np.array([i for i in range(N) if i not in set(fixed)], dtype=np.intp)
    n = len(free)
    J = [j[np.ix_(free, free)] for j in Js]
    f = [v[free] for v in F]
    out = [np.zeros(N) for _ in range(S)]
    if S * n <= DENSE_SHOOTING:
        A = np.zeros((S * n, S * n))
        for i in range(S):
            A[i * n:(i + 1) * n, i * n:(i + 1) * n] += J[i]
            j = (i + 1) % S
            A[i * n:(i + 1) * n, j * n:(j + 1) * n] -= np.eye(n)
        rhs = -np.concatenate(f)
        try:
            d = np.linalg.solve(A, rhs)
        except np.linalg.LinAlgError:
            d = np.linalg.lstsq(A, rhs, rcond=None)[0]
        for i in range(S):
            out[i][free] = d[i * n:(i + 1) * n]
        return out
    M, c = np.eye(n), np.zeros(n)
    for i in range(S):
        M, c = J[i] @ M, J[i] @ c + f[i]
    try:
        d0 = np.linalg.solve(np.eye(n) - M, c)
    except np.linalg.LinAlgError:
        d0 = np.linalg.lstsq(np.eye(n) - M, c, rcond=None)[0]
    d = d0
    for i in range(S):
        out[i][free] = d
        d = J[i] @ d + f[i]
    return out


def for_case(case: int, controller: str, **options) -> Analysis:
    """analyse() of the teleoperation System studies.system.configure(case=..., controller=...,
    **options) with the case's period and settle_after (scenarios/caseN.toml [case])."""
    from studies.system import case_constants, configure
    constants = case_constants(case)
    analysis_options = {k: options.pop(k) for k in ("tol", "max_iterations", "max_grid_multiple", "method", "guess", "segment")
                        if k in options}
    system = configure(case=case, controller=controller, **options)
    return analyse(system, constants.period, constants.settle_after, **analysis_options)
