"""Model-mediated teleoperation (`mmt`; Mitra & Niemeyer 2008; survey Passenberg, Peer, Buss 2010):
the slave site estimates the environment online and sends the estimate; the master site renders
the estimate at once, so the operator feels the model, not the delayed force.

Each site first compensates its robot (controllers/twosite.py), which leaves
    m_bar x'' = f' + f + w          m_bar = m(q) / l^2, f' the law's task-space force,
                                    f the measured interaction force (f_h, f_e), w = -d / l
and runs a local disturbance observer on it (controllers/twosite.py: the paper's NDOB for one
robot, w^' = L (w - w^)), built into each site's force law below; the delay never touches it.

remote (slave site), sample n; ~ means as received (delayed):
    tracking    f_s' = m_bar_s (K_p (x_m~ / alpha - x_s) + K_d (x_m'~ / alpha - x_s')) - f_e - w_s^
                (with w_s^ = w_s: e = x_m~ / alpha - x_s obeys e'' + K_d e' + K_p e = x_m''~ / alpha)
    estimate    recursive least squares with forgetting lambda of the environment model
                    -f_e = k x_s + b x_s' + c,   phi = (x_s, x_s', 1),  theta = (k, b, c):
                    g = P phi / (lambda + phi' P phi),  theta += g (-f_e - phi' theta),
                    P <- (P - g phi' P) / lambda   (P <- P - g phi' P once trace P >= p_max:
                    no wind-up while the motion does not excite the model)
                from the nominal environment theta_0 = (k_e, b_e, -k_e x_0) and P_0 = p_0 I
    sends       theta^ (k_hat_tx, b_hat_tx, c_hat_tx)
local (master site), sample n:
    rendered    theta_r follows theta~, its change bounded so that the rendered force moves by at
                most df_rate dT per sample (dF = beta (dk x_m + db x_m') / alpha + beta dc; a larger
                change is scaled down): a model update cannot kick the operator; k_r, b_r >= 0
                (a passive model is rendered, whatever the estimate)
    model force f^ = -(k_r x_m / alpha + b_r x_m' / alpha + c_r): the environment's force at
                x_s = x_m / alpha; the operator should feel beta f^ (e_M = f_h + beta f^ -> 0)
    force loop  with the operator model f_h = f_rh - b_h x_m' - k_h x_m (as the paper's laws):
                e_M' = f_rh' - (k_h + beta k_r / alpha) x_m' - G x_m'',  G = b_h + beta b_r / alpha;
                asking e_M' = -k_F e_M gives the master's acceleration and force
                    a* = (f_rh' - (k_h + beta k_r / alpha) x_m' + k_F e_M) / G
                    f_m' = m_bar_m a* - f_h - w_m^
    sends       x_m, x_m'
With a right model (theta_r = theta_e) and e_M = 0 the operator feels f_h = (beta / alpha)
(k_e x_m + b_e x_m') + ...: the ideal (beta / alpha) Z_e, at any delay. The delay shows in the
slave's lag behind the master (e_P,T removes it) and in how long a changed environment takes to
reach the master's model. Not passive as a whole: the loop is stable because each site is
(the master renders a passive model through a local loop, the slave tracks locally); a wrong
model puts the rendered wall in the wrong place, and the slave tracks the master into the real
one with its full stiffness (no force bound yet, docs/LIMITS.md).
"""
from __future__ import annotations

from dataclasses import dataclass

from controllers.common import Scaling
from controllers.parts import MASTER_MODEL, SLAVE_MODEL, ParameterGroup, Part, Port
from controllers.twosite import SCALING, advance_observer, observed, observer_forcing, site_torque
from plant.params import Checked, ParameterError, param
from plant.robot import RobotParams, task_mass


@dataclass(frozen=True)
class Observer(Checked):
    L: float = param(100.0, "rad/s", "gain of the site's disturbance observer (its bandwidth)", "positive")


@dataclass(frozen=True)
class Tracking(Checked):
    K_p: float = param(2500.0, "1/s2", "slave tracking: acceleration per metre of position error", "nonnegative")
    K_d: float = param(100.0, "1/s", "slave tracking: acceleration per m/s of velocity error", "nonnegative")


@dataclass(frozen=True)
class Estimator(Checked):
    forgetting: float = param(0.999, "1", "RLS forgetting factor lambda (memory of about dT / (1 - lambda))",
                              "positive")
    p_0: float = param(1e4, "1", "RLS initial covariance P_0 = p_0 I", "positive")
    p_max: float = param(1e8, "1", "RLS covariance bound: no forgetting once trace P reaches it", "positive")

    def __post_init__(self):
        super().__post_init__()
        if not self.forgetting <= 1.0:
            raise ParameterError(f"forgetting = {self.forgetting!r}: expected 0 < lambda <= 1")


@dataclass(frozen=True)
class EnvironmentPrior(Checked):
    """The nominal environment the estimate starts from (the system's, by default)."""
    k_0: float = param(100.0, "N/m", "initial stiffness estimate", "nonnegative", same_as="environment.k")
    b_0: float = param(200.0, "N.s/m", "initial damping estimate", "nonnegative", same_as="environment.b")
    x0_0: float = param(0.0, "m", "initial rest-position estimate", same_as="environment.x0")


@dataclass(frozen=True)
class Rendering(Checked):
    k_F: float = param(200.0, "1/s", "master force loop: rate at which e_M = f_h + beta f^ decays", "positive")
    df_rate: float = param(500.0, "N/s", "largest rate of the rendered force's change by a model update",
                           "positive")


@dataclass(frozen=True)
class OperatorModel(Checked):
    b_h: float = param(200.0, "N.s/m", "operator damping b_h", "positive", same_as="operator.b")
    k_h: float = param(100.0, "N/m", "operator stiffness k_h", "nonnegative", same_as="operator.k")


OBSERVER = ParameterGroup(Observer, shared=True)


def rls_update(theta: tuple, P: tuple, phi: tuple, target: float, est: Estimator) -> tuple[tuple, tuple]:
    """One step of recursive least squares with forgetting (the remote part's docstring); P is
    the 3 x 3 covariance, row by row."""
    Pphi = tuple(P[3 * i] * phi[0] + P[3 * i + 1] * phi[1] + P[3 * i + 2] * phi[2] for i in range(3))
    den = est.forgetting + phi[0] * Pphi[0] + phi[1] * Pphi[1] + phi[2] * Pphi[2]
    gain = tuple(p / den for p in Pphi)
    err = target - (phi[0] * theta[0] + phi[1] * theta[1] + phi[2] * theta[2])
    theta = tuple(t + g * err for t, g in zip(theta, gain))
    P = tuple(P[3 * i + j] - gain[i] * Pphi[j] for i in range(3) for j in range(3))
    if P[0] + P[4] + P[8] < est.p_max:
        P = tuple(p / est.forgetting for p in P)
    return theta, P


class Local(Part):
    inputs = (Port("q_m", "rad", "master joint angle", "master.q"),
              Port("qd_m", "rad/s", "master joint velocity", "master.qd"),
              Port("f_h", "N", "operator force, measured at the master", "operator.f"),
              Port("f_rh_dot", "N/s", "time derivative of the operator's exogenous force", "operator.f_r_dot"),
              Port("k_rx", "N/m", "environment stiffness estimate as received", "peer.k_hat_tx"),
              Port("b_rx", "N.s/m", "environment damping estimate as received", "peer.b_hat_tx"),
              Port("c_rx", "N", "environment offset estimate as received", "peer.c_hat_tx"))
    outputs = (Port("tau_m", "N.m", "control torque for the master", "master.tau"),
               Port("x_m_tx", "m", "master position sent to the remote part"),
               Port("xd_m_tx", "m/s", "master velocity sent to the remote part"),
               Port("k_r", "N/m", "stiffness of the rendered environment model"),
               Port("b_r", "N.s/m", "damping of the rendered environment model"),
               Port("c_r", "N", "offset of the rendered environment model"),
               Port("e_M", "N", "rendering error f_h + beta f^ (f^: the model's force at x_m / alpha)"),
               Port("dist_hat_m", "N", "master disturbance observer's estimate w_m^ = -d_m / l_m"))
    parameters = (ParameterGroup(Rendering), ParameterGroup(OperatorModel), OBSERVER, MASTER_MODEL, SCALING)

    def __init__(self, rendering: Rendering, operator: OperatorModel, observer: Observer, master: RobotParams,
                 scaling: Scaling):
        self.rendering, self.operator, self.observer, self.master, self.scaling = \
            rendering, operator, observer, master, scaling

    @classmethod
    def from_parameters(cls, read):
        return cls(read(Rendering), read(OperatorModel), read(Observer), read(RobotParams, "master_"),
                   read(Scaling))

    def _rendered(self, theta_r: tuple, received: tuple, x: float, xd: float, dt: float) -> tuple:
        """theta_r moved towards the received model, the rendered force's jump bounded."""
        a, beta = self.scaling.alpha, self.scaling.beta
        dk, db, dc = (r - t for r, t in zip(received, theta_r))
        jump = abs(beta * ((dk * x + db * xd) / a + dc))
        bound = self.rendering.df_rate * dt
        share = 1.0 if jump <= bound else bound / jump
        k, b, c = (t + share * d for t, d in zip(theta_r, (dk, db, dc)))
        return max(k, 0.0), max(b, 0.0), c

    def _sample(self, z: float, theta_r: tuple, y: tuple):
        q_m, qd_m, f_h, f_rh_dot = y[:4]
        p, op, s, g = self.master, self.operator, self.scaling, self.rendering
        x, xd, mass = p.l * q_m, p.l * qd_m, task_mass(p, q_m)
        k, b, c = theta_r
        e_M = f_h - s.beta * (k * x / s.alpha + b * xd / s.alpha + c)
        acc = (f_rh_dot - (op.k_h + s.beta * k / s.alpha) * xd + g.k_F * e_M) / (op.b_h + s.beta * b / s.alpha)
        w_hat = observed(self.observer.L, mass, z, xd)
        force = mass * acc - f_h - w_hat
        forcing = observer_forcing(self.observer.L, mass, xd, force, f_h)
        outputs = (site_torque(p, q_m, qd_m, f_h, force), x, xd, k, b, c, e_M, w_hat)
        return (z, forcing, theta_r), outputs

    def start(self, y):
        p = self.master
        xd = p.l * y[1]
        z = -self.observer.L * task_mass(p, y[0]) * xd          # w^(0) = 0
        k, b, c = y[4:7]
        return self._sample(z, (max(k, 0.0), max(b, 0.0), c), y)

    def step(self, state, y, dt):
        z, forcing, theta_r = state
        z = advance_observer(self.observer.L, z, forcing, dt)
        p = self.master
        theta_r = self._rendered(theta_r, tuple(y[4:7]), p.l * y[0], p.l * y[1], dt)
        return self._sample(z, theta_r, y)


class Remote(Part):
    inputs = (Port("q_s", "rad", "slave joint angle", "slave.q"),
              Port("qd_s", "rad/s", "slave joint velocity", "slave.qd"),
              Port("f_e", "N", "environment force, measured at the slave", "environment.f"),
              Port("x_m_rx", "m", "master position as received from the local part", "peer.x_m_tx"),
              Port("xd_m_rx", "m/s", "master velocity as received from the local part", "peer.xd_m_tx"))
    outputs = (Port("tau_s", "N.m", "control torque for the slave", "slave.tau"),
               Port("k_hat_tx", "N/m", "environment stiffness estimate k^, sent to the local part"),
               Port("b_hat_tx", "N.s/m", "environment damping estimate b^, sent to the local part"),
               Port("c_hat_tx", "N", "environment offset estimate c^ (-k x0 - f_re), sent to the local part"),
               Port("dist_hat_s", "N", "slave disturbance observer's estimate w_s^ = -d_s / l_s"))
    parameters = (ParameterGroup(Tracking), ParameterGroup(Estimator), ParameterGroup(EnvironmentPrior), OBSERVER,
                  SLAVE_MODEL, SCALING)

    def __init__(self, tracking: Tracking, estimator: Estimator, prior: EnvironmentPrior, observer: Observer,
                 slave: RobotParams, scaling: Scaling):
        self.tracking, self.estimator, self.prior, self.observer, self.slave, self.scaling = \
            tracking, estimator, prior, observer, slave, scaling

    @classmethod
    def from_parameters(cls, read):
        return cls(read(Tracking), read(Estimator), read(EnvironmentPrior), read(Observer),
                   read(RobotParams, "slave_"), read(Scaling))

    def _sample(self, z: float, theta: tuple, P: tuple, y: tuple):
        q_s, qd_s, f_e, x_m_rx, xd_m_rx = y
        p, t, a = self.slave, self.tracking, self.scaling.alpha
        x, xd, mass = p.l * q_s, p.l * qd_s, task_mass(p, q_s)
        theta, P = rls_update(theta, P, (x, xd, 1.0), -f_e, self.estimator)
        w_hat = observed(self.observer.L, mass, z, xd)
        force = mass * (t.K_p * (x_m_rx / a - x) + t.K_d * (xd_m_rx / a - xd)) - f_e - w_hat
        forcing = observer_forcing(self.observer.L, mass, xd, force, f_e)
        outputs = (site_torque(p, q_s, qd_s, f_e, force), *theta, w_hat)
        return (z, forcing, theta, P), outputs

    def start(self, y):
        p, prior, p_0 = self.slave, self.prior, self.estimator.p_0
        z = -self.observer.L * task_mass(p, y[0]) * p.l * y[1]   # w^(0) = 0
        theta = (prior.k_0, prior.b_0, -prior.k_0 * prior.x0_0)
        P = (p_0, 0.0, 0.0, 0.0, p_0, 0.0, 0.0, 0.0, p_0)
        return self._sample(z, theta, P, y)

    def step(self, state, y, dt):
        z, forcing, theta, P = state
        return self._sample(advance_observer(self.observer.L, z, forcing, dt), theta, P, y)

