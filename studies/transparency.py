"""Frequency-domain transparency (Lawrence 1993; Hashtrudi-Zaad and Salcudean 2001).

The operator's exogenous force is a multisine r(t) whose frequencies are harmonics of its base
period T (plant.profiles, `base_period`), so over the run's last three periods (after the
transients and Case II's disturbance switches) a DFT over whole periods sees each excited
frequency exactly (rectangular window, no leakage). With r as the instrument
(it is the only exogenous input correlated with the response), every transfer function is a
ratio of cross-spectra with r, averaged over half-overlapping segments of one period:

  transmitted impedance   Z_t(jw) = F_h / V_m = S_r,fh / S_r,vm, with the force of a row held over
                          the step and V_m its mean velocity over it (`held_ports`)
  (eq. (4): f_h = f_rh - b_h x_m' - k_h x_m is the force on the master; e_P, e_F -> 0 gives
   f_h = -beta f_e = (beta/alpha) Z_e v_m with Z_e(jw) = b_e + k_e/(jw), since f_e = -Z_e v_s)
  ideal                   Z_t = (beta / alpha) Z_e
  position tracking       G_P = X_s / X_m     (ideal 1 / alpha)
  force tracking          G_F = -beta F_e / F_h  (ideal 1)
  coherence               gamma^2 of r with v_m and with f_h (1: the response is all due to r)
  transparency error      mean over the excited band of |ln(Z_t / ((beta/alpha) Z_e))|, the complex
                          logarithm: sqrt(ln^2 |ratio| + phase^2), magnitude and phase together
                          (0: ideal; 0.1: 10 % off, or 5.7 degrees, on average); delay shows
                          mostly as phase
  magnitude-only error    mean over the band of |log10 |Z_t / ((beta/alpha) Z_e)|| (the earlier score)
  felt impedance          the least-squares fit of Z_t(jw) ~ m jw + B + K / (jw) over the excited
                          band (`felt_impedance`): felt mass m [kg], damping B [N s/m], stiffness
                          K [N/m] with their standard errors and the fit's relative residual; the
                          ideal's are m = 0, B = (beta/alpha) b_e, K = (beta/alpha) k_e (the scaled
                          environment alone: the ideal includes no master or operator dynamics)
  perceptual error        max over the excited band of |Z_t / Z_ideal - 1|, against a just-noticeable
                          difference (JND, default 15 %)
"""
from __future__ import annotations

import numpy as np

from plant.profiles import ProfileSpec, make_profile, multisine_frequencies

PERIODS = 3   # the estimate uses the last three periods of the excitation
# Weber fraction for stiffness (docs/MODEL.md, section "Transparency"): below it a human cannot
# tell two impedances apart
JND = 0.15


def felt_impedance(omega, z) -> dict:
    """Fit Z(jw) ~ m jw + B + K / (jw) to the complex samples z at the angular frequencies omega.

    Each frequency counts by its relative error (the equations are divided by |z|), so the fit
    is not decided by the bins where |Z| is largest. Returns m, B, K, their standard errors
    (sigma_m, ...: from the residual's variance and the normal equations) and `residual`, the
    RMS of |Z_fit - z| / |z| over the band (0: the three parameters explain Z exactly)."""
    w, z = np.asarray(omega, float), np.asarray(z, complex)
    weight = 1.0 / np.abs(z)
    # rows: Re Z = B; Im Z = m w - K / w
    a = np.vstack([np.column_stack([np.zeros_like(w), np.ones_like(w), np.zeros_like(w)]) * weight[:, None],
                   np.column_stack([w, np.zeros_like(w), -1.0 / w]) * weight[:, None]])
    b = np.concatenate([z.real * weight, z.imag * weight])
    theta, *_ = np.linalg.lstsq(a, b, rcond=None)
    m, damping, k = (float(x) for x in theta)
    fit = m * 1j * w + damping + k / (1j * w)
    dof = max(1, len(b) - 3)
    variance = float(np.sum((a @ theta - b) ** 2)) / dof
    cov = variance * np.linalg.inv(a.T @ a)
    sigma = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return {"m": m, "B": damping, "K": k, "sigma_m": float(sigma[0]), "sigma_B": float(sigma[1]),
            "sigma_K": float(sigma[2]), "residual": float(np.sqrt(np.mean(np.abs(fit - z) ** 2 / np.abs(z) ** 2)))}


def perceptual_error(z_t, z_ideal) -> float:
    """max over the band of |Z_t / Z_ideal - 1|: the largest relative difference in what is felt."""
    return float(np.max(np.abs(np.asarray(z_t) / np.asarray(z_ideal) - 1.0)))


def excitation_spec(start: dict) -> ProfileSpec:
    """The multisine of an operator's or environment's start values (fr_profile, fr_offset, ...)."""
    return ProfileSpec(**{f: start[f"fr_{f}"] for f in ("profile", "offset", "amplitude", "omega", "omega_end",
                                                        "count", "base_period")})


def responses(data: dict, spec: ProfileSpec, series: dict) -> tuple[np.ndarray, dict, dict]:
    """Frequency responses from the multisine `spec` (the run's only exogenous input correlated
    with the response: the instrument) to each of `series`, S_r,y / S_r,r at the excited
    frequencies over the run's last PERIODS base periods; and the coherence of r with each.
    Returns (omega, responses, coherences)."""
    from scipy import signal
    t = np.asarray(data["time"])
    value = make_profile(spec).value
    r = np.array([value(x) for x in t.tolist()])
    fs = 1.0 / float(np.median(np.diff(t)))
    keep = t > t[-1] - PERIODS * spec.base_period + 0.5 / fs
    n = int(round(spec.base_period * fs))
    welch = dict(fs=fs, window="boxcar", nperseg=n, noverlap=n // 2)
    freq, s_rr = signal.welch(r[keep], detrend="constant", **welch)
    w_excited = np.array(multisine_frequencies(spec.omega, spec.omega_end, spec.count, spec.base_period))
    bins = np.rint(w_excited / (2 * np.pi) * n / fs).astype(int)
    out, coherent = {}, {}
    for name, y in series.items():
        y = np.asarray(y)[keep]
        out[name] = signal.csd(r[keep], y, detrend="constant", **welch)[1][bins] / s_rr[bins]
        coherent[name] = signal.coherence(r[keep], y, **welch)[1][bins]
    return 2 * np.pi * freq[bins], out, coherent


def identify(data: dict, operator_start: dict, b_e: float, k_e: float, alpha: float, beta: float) -> dict:
    """Z_t, G_P, G_F, the felt impedance and the errors of an operator-excited run; "ports" is
    its column of the hybrid matrix (`port_responses`), from the same cross-spectra."""
    ports = held_ports(data)
    w, s, coherence = responses(ports, excitation_spec(operator_start),
                                {**_port_series(ports), "xm": np.asarray(data["master.x"])[:-1],
                                 "xs": np.asarray(data["slave.x"])[:-1]})
    column = _column(w, s, coherence)
    s = {"vm": s["V_h"], "fh": s["F_h"], "xm": s["xm"], "xs": s["xs"], "fe": beta * s["F_e"]}
    coherence = {"vm": coherence["V_h"], "fh": coherence["F_h"]}
    z_t = s["fh"] / s["vm"]
    z_e = b_e + k_e / (1j * w)
    ratio = z_t / (beta / alpha * z_e)
    g_p = s["xs"] / s["xm"]
    g_f = s["fe"] / s["fh"]
    scale = beta / alpha
    felt = felt_impedance(w, z_t)
    return {"omega": w, "z_t": z_t, "z_ideal": scale * z_e, "ratio": ratio, "g_p": g_p, "g_f": g_f, "ports": column,
            "coherence_vm": coherence["vm"], "coherence_fh": coherence["fh"],
            "error": float(np.mean(np.abs(np.log(ratio)))),
            "error_magnitude": float(np.mean(np.abs(np.log10(np.abs(ratio))))),
            "perceptual_error": perceptual_error(z_t, scale * z_e),
            **{f"felt_{k}": v for k, v in felt.items()},
            "ideal_m": 0.0, "ideal_B": scale * b_e, "ideal_K": scale * k_e,
            "felt_B_ratio": felt["B"] / (scale * b_e) if b_e else float("nan"),
            "felt_K_ratio": felt["K"] / (scale * k_e) if k_e else float("nan")}


# -- the hybrid matrix (Hannaford 1989) -----------------------------------------------------------
def held_ports(data: dict) -> dict:
    """Hannaford's port variables as the co-simulation exchanges power, rows 0 .. N-2 of a run:
    F_h = f_h and F_e = -f_e (the force the slave puts on the environment, so F_e = Z_e V_s) of
    row k are held over [t_k, t_k+1] (the operator and the environment come after the robots in
    the order: a robot steps with the force of the row it starts from), and the velocity conjugate
    to a held force is the step's mean, V = (x_k+1 - x_k) / h, so that F V h is the work done in
    the step (docs/MODEL.md 4.0): Re Z < 0 then says exactly that a port generates energy. The
    sampled x'(t_k) instead would lead the held force by half a step, a phase error w h / 2
    that reads as a damping K h / 2 too high against a stiffness K."""
    t = data["time"]
    return {"time": np.asarray(t, dtype=float)[:-1], "F_h": np.asarray(data["operator.f"], dtype=float)[:-1],
            "V_h": step_mean_velocity(t, data["master.x"]), "V_s": step_mean_velocity(t, data["slave.x"]),
            "F_e": -np.asarray(data["environment.f"], dtype=float)[:-1]}


def step_mean_velocity(t, x) -> np.ndarray:
    """(x_k+1 - x_k) / (t_k+1 - t_k), k = 0 .. N-2: the velocity conjugate to a force held over each step."""
    return np.diff(np.asarray(x, dtype=float)) / np.diff(np.asarray(t, dtype=float))


def port_responses(data: dict, spec: ProfileSpec) -> dict:
    """One column of the hybrid matrix's data: the responses of F_h, V_h, V_s, F_e (held_ports)
    to the run's multisine `spec`, with omega and the worst coherence."""
    ports = held_ports(data)
    return _column(*responses(ports, spec, _port_series(ports)))


PORTS = ("F_h", "V_h", "V_s", "F_e")


def _port_series(ports: dict) -> dict:
    return {k: ports[k] for k in PORTS}


def _column(w, resp: dict, coherence: dict) -> dict:
    return {"omega": w, **{k: resp[k] for k in PORTS}, "coherence": min(float(np.min(coherence[k])) for k in PORTS)}


def hybrid_matrix(operator_run: tuple[dict, ProfileSpec], environment_run: tuple[dict, ProfileSpec]) -> dict:
    """[F_h; -V_s] = H [V_h; F_e] per excited frequency, from two runs of the same loop at the
    same operating point: one excited at the operator (its multisine the instrument), one at the
    environment (its multisine, same frequencies). Each run gives one column of responses
    (`port_responses`). The two runs need neither Z_e = 0 nor V_h = 0: any two independent
    excitations identify H (a free slave or a held master would linearise the robots about other
    operating points). Returns omega, h11, h12, h21, h22 (complex arrays) and the worst coherence
    of the two runs."""
    return hybrid_of(*(port_responses(data, spec) for data, spec in (operator_run, environment_run)))


def hybrid_of(operator: dict, environment: dict) -> dict:
    """H from the port responses of an operator-excited and an environment-excited run."""
    if not np.allclose(operator["omega"], environment["omega"]):
        raise ValueError("the two runs excite different frequencies: expected the same multisine grid")
    return {"omega": operator["omega"], **hybrid_from_columns(operator, environment),
            "coherence": min(operator["coherence"], environment["coherence"])}


def hybrid_from_columns(a: dict, b: dict) -> dict:
    """H = Y X^-1 from two columns of port responses a, b (dicts of F_h, V_h, V_s, F_e per
    frequency, each the response to one independent excitation):
    Y = [[F_h,a, F_h,b], [-V_s,a, -V_s,b]], X = [[V_h,a, V_h,b], [F_e,a, F_e,b]]."""
    det = a["V_h"] * b["F_e"] - b["V_h"] * a["F_e"]
    # Y X^-1 with X^-1 = [[F_e,b, -V_h,b], [-F_e,a, V_h,a]] / det
    return {"h11": (a["F_h"] * b["F_e"] - b["F_h"] * a["F_e"]) / det,
            "h12": (b["F_h"] * a["V_h"] - a["F_h"] * b["V_h"]) / det,
            "h21": (-a["V_s"] * b["F_e"] + b["V_s"] * a["F_e"]) / det,
            "h22": (-b["V_s"] * a["V_h"] + a["V_s"] * b["V_h"]) / det}


def hybrid_difference(h: dict, reference: dict, z0) -> float:
    """The largest difference between two hybrid matrices over the band, relative to the largest
    entry at each frequency, with the entries made dimensionless by an impedance scale z0
    (per frequency; the ideal's |Z_ideal| is natural): h11 / z0, h12, h21, h22 z0. An entry that
    is ideally 0 (h11, h22 of a transparent law) is then judged against the ones that carry the
    signal, not against itself."""
    z0 = np.asarray(z0, dtype=float)
    def scaled(m):
        return np.stack([m["h11"] / z0, m["h12"], m["h21"], m["h22"] * z0])
    a, b = scaled(h), scaled(reference)
    return float(np.max(np.max(np.abs(a - b), axis=0) / np.max(np.abs(b), axis=0)))


def transmitted(h: dict, z_e) -> np.ndarray:
    """Z_t = (h11 + (h11 h22 - h12 h21) Z_e) / (1 + h22 Z_e): what the operator feels with an
    environment of impedance Z_e (np.inf: the infinitely stiff wall)."""
    h11, h12, h21, h22 = h["h11"], h["h12"], h["h21"], h["h22"]
    z_e = np.broadcast_to(np.asarray(z_e, complex), h11.shape)
    wall = np.isinf(z_e)
    if wall.all():
        with np.errstate(divide="ignore", invalid="ignore"):   # h22 = 0: an infinitely stiff wall is rendered
            return h11 - h12 * h21 / h22
    finite = np.where(wall, 0, z_e)
    out = (h11 + (h11 * h22 - h12 * h21) * finite) / (1 + h22 * finite)
    return np.where(wall, h11 - h12 * h21 / np.where(wall, h22, 1), out)


def z_width(h: dict) -> tuple[np.ndarray, np.ndarray]:
    """(Z_t at Z_e = 0, Z_t at Z_e -> infinity) = (h11, h11 - h12 h21 / h22): the range a law can
    display (Colgate and Brown 1994; for teleoperators Hashtrudi-Zaad and Salcudean 2001)."""
    return h["h11"], transmitted(h, np.inf)


def llewellyn(h: dict) -> dict:
    """Llewellyn's frequency conditions on the hybrid matrix: Re h11 >= 0, Re h22 >= 0 and
    eta(w) = -cos(arg(h12 h21)) + 2 Re h11 Re h22 / |h12 h21| >= 1 at every frequency. From
    identified data the pole conditions (h11, h22 without right-half-plane poles) cannot be
    checked; they are reported as not checked."""
    h11, h12, h21, h22 = h["h11"], h["h12"], h["h21"], h["h22"]
    p = h12 * h21
    eta = -np.cos(np.angle(p)) + 2 * h11.real * h22.real / np.abs(p)
    frequency_ok = bool(np.all(h11.real >= 0) and np.all(h22.real >= 0) and np.all(eta >= 1))
    return {"eta": eta, "eta_min": float(np.min(eta)), "re_h11_min": float(np.min(h11.real)),
            "re_h22_min": float(np.min(h22.real)), "frequency_conditions": frequency_ok, "poles": "not checked"}
