"""Gains of a two-site law derived for stiff contact (docs/MODEL.md 4.7), from the robots, the
environment range the law is meant for and the scalings; nothing here is tuned by measurement.

After the site compensation and with the site observers each robot is the mass m_bar of
m_bar x'' = f' + f. In a steady contact with an environment of stiffness k_e a slave held by a
position spring K against the master's position sits at x_s = K / (K + k_e) x_m, so the
operator feels K / (K + k_e) of the environment's stiffness (section 9's felt K over the
ideal): a ratio within the just-noticeable difference (15 %) needs K >= 5.7 k_e, and
`STIFFNESS_FACTOR` = 10 gives 0.91 at the stiffest environment and more at softer ones.
"""
from __future__ import annotations

import math

STIFFNESS_FACTOR = 10.0
# what the project's designs are for: Case II's environment (the stiffer of the cases) and its
# robots' task-space masses m_bar = m0 / l^2 (master 5 / 0.5^2, slave 10 / 0.5^2)
K_E_MAX = 20000.0     # N/m
MASTER_MASS = 20.0    # kg
SLAVE_MASS = 40.0     # kg


def critical_damping(stiffness: float, mass: float) -> float:
    """2 sqrt(K m): the damping of a mass on a spring with damping ratio 1."""
    return 2.0 * math.sqrt(stiffness * mass)


def pd_damping_for_contact(k_e_max: float = K_E_MAX, master_mass: float = MASTER_MASS,
                           slave_mass: float = SLAVE_MASS, alpha: float = 1.0, beta: float = 0.2) -> dict:
    """pd-damping's K_s, K_m, B_s, B_m: the slave's spring STIFFNESS_FACTOR k_e_max, the master's
    the force scaling asks for (K_m = beta K_s / alpha, section 4.4), each damping critical for
    its robot on its own spring (the slave's in the stiffest contact, K_s + k_e_max)."""
    K_s = STIFFNESS_FACTOR * k_e_max
    K_m = beta * K_s / alpha
    return {"K_s": K_s, "K_m": K_m, "B_s": critical_damping(K_s + k_e_max, slave_mass),
            "B_m": critical_damping(K_m, master_mass)}
