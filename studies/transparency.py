"""Frequency-domain transparency (Lawrence 1993; Hashtrudi-Zaad and Salcudean 2001).

The operator's exogenous force is a multisine r(t) whose frequencies are harmonics of its base
period T (plant.profiles, `base_period`), so over the run's last three periods (after the
transients and Case II's disturbance switches) a DFT over whole periods sees each excited
frequency exactly (rectangular window, no leakage). With r as the instrument
(it is the only exogenous input correlated with the response), every transfer function is a
ratio of cross-spectra with r, averaged over half-overlapping segments of one period:

  transmitted impedance   Z_t(jw) = F_h / V_m = S_r,fh / S_r,vm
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


def identify(data: dict, operator_start: dict, b_e: float, k_e: float, alpha: float, beta: float) -> dict:
    from scipy import signal
    spec = ProfileSpec(**{f: operator_start[f"fr_{f}"] for f in ("profile", "offset", "amplitude", "omega",
                                                                 "omega_end", "count", "base_period")})
    t = np.asarray(data["time"])
    r = np.array([make_profile(spec).value(x) for x in t])
    fs = 1.0 / float(np.median(np.diff(t)))
    keep = t > t[-1] - PERIODS * spec.base_period + 0.5 / fs
    n = int(round(spec.base_period * fs))
    series = {"vm": data["master.xd"], "fh": data["operator.f"], "xm": data["master.x"], "xs": data["slave.x"],
              "fe": -beta * np.asarray(data["environment.f"])}

    def cross(y):
        f, s = signal.csd(r[keep], np.asarray(y)[keep], fs=fs, window="boxcar", nperseg=n, noverlap=n // 2,
                          detrend="constant")
        return f, s

    freq, s_rr = signal.welch(r[keep], fs=fs, window="boxcar", nperseg=n, noverlap=n // 2, detrend="constant")
    w_excited = np.array(multisine_frequencies(spec.omega, spec.omega_end, spec.count, spec.base_period))
    bins = np.rint(w_excited / (2 * np.pi) * n / fs).astype(int)
    s = {k: cross(v)[1][bins] for k, v in series.items()}
    w = 2 * np.pi * freq[bins]
    z_t = s["fh"] / s["vm"]
    z_e = b_e + k_e / (1j * w)
    ratio = z_t / (beta / alpha * z_e)
    g_p = s["xs"] / s["xm"]
    g_f = s["fe"] / s["fh"]

    def coherence(y):
        _, c = signal.coherence(r[keep], np.asarray(y)[keep], fs=fs, window="boxcar", nperseg=n, noverlap=n // 2)
        return c[bins]

    scale = beta / alpha
    felt = felt_impedance(w, z_t)
    return {"omega": w, "z_t": z_t, "z_ideal": scale * z_e, "ratio": ratio, "g_p": g_p, "g_f": g_f,
            "coherence_vm": coherence(series["vm"]), "coherence_fh": coherence(series["fh"]),
            "error": float(np.mean(np.abs(np.log(ratio)))),
            "error_magnitude": float(np.mean(np.abs(np.log10(np.abs(ratio))))),
            "perceptual_error": perceptual_error(z_t, scale * z_e),
            **{f"felt_{k}": v for k, v in felt.items()},
            "ideal_m": 0.0, "ideal_B": scale * b_e, "ideal_K": scale * k_e,
            "felt_B_ratio": felt["B"] / (scale * b_e) if b_e else float("nan"),
            "felt_K_ratio": felt["K"] / (scale * k_e) if k_e else float("nan")}
