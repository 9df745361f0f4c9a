"""The sliding-mode motion controller with conditional integrators (safety paper section 4).

The controller tracks a generalised speed reference v_r = [v_x,r, v_y,r, psi_dot_r] (eq 13)
with the generalised force F = [F_x, F_y, M_z] (eq 2) as its (virtual) control input:

* feedforward (eq 14):            F_r = M (g(v_r) + v_r') + R(v_r)
* input-output linearisation (16): F = M Delta_a + F_r - M (g(v_r) - g(v)) - R(v_r) + R(v),
  which turns the error dynamics (15) into e_v' = Delta_a + D_a (eqs 17, 18) per channel
  j in {x, y, psi};
* the sliding-mode law with a conditional integrator (eq 19):

      Delta_a_j = -k_a,j sat(sigma_j / eps_j),  sigma_j = e_j + k_eta,j eta_j,
      eta_j'    = -k_eta,j eta_j + eps_j sat(sigma_j / eps_j).

Here M = diag(m, m, I_z), g(v) = [-v_y psi', v_x psi', 0] (eq 4) and R(v) the resistance forces
(Appendix 1), evaluated with :func:`core.vehicle.resistance` (no second copy of the model).

Notes on the printed equations (conversion slips; see also ``docs/pitfalls.md``):

* eq (26) prints the constant term of the characteristic polynomial as k_a/eps; eq (25) gives
  lambda^2 + (k_a/eps) lambda + k_a k_eta / eps (what :func:`linear_regime` returns; tested).
* the set Xi of eq (21) prints |sigma_j| <= eps_j / k_eta,j; the argument of the proof (the
  boundary layer |sigma| <= eps is invariant once (20) holds, and there |eta| <= eps / k_eta,
  so |e| <= |sigma| + k_eta |eta| <= 2 eps) gives |sigma_j| <= eps_j, |eta_j| <= eps_j/k_eta,j.
* Table A1's x-channel gains do not satisfy the reaching condition (20) even for D = 0:
  2 k_eta,x eps_x = 7.48 > k_a,x = 2.9 (:func:`reaching_margin`). (20) is sufficient only; the
  x channel still behaves as a PI loop with omega_n = 1.94 rad/s, zeta = 0.44 in its linear
  range.

The integrator is discretised exactly for a zero-order-held saturation,
eta+ = exp(-k h) eta + (1 - exp(-k h)) (eps / k) sat, so claim 1 of Proposition 4.1
(|eta| <= eps / k_eta) holds in discrete time for any step h.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..numeric import BufferedFunction
from ..params import SlidingModeGains, VehicleParams
from ..vehicle import VehicleModel


class ControlError(ValueError):
    """A bad controller or reference option (one-line message)."""


CHANNELS = ("x", "y", "psi")
"""The three degrees of freedom j of eq (18), in the order of v = [v_x, v_y, psi_dot]."""


def sat(w):
    """sat(w) = sgn(w) min(1, |w|) (after eq 19), elementwise."""
    return np.clip(w, -1.0, 1.0)


def law(e, eta, k_a, k_eta, eps):
    """The continuous-time law of eq (19) for one or several channels.

    Parameters
    ----------
    e : float or array_like
        Tracking error e_v,j = v_j - v_r,j.
    eta : float or array_like
        Conditional-integrator state eta_j.
    k_a, k_eta, eps : float or array_like
        Gains k_a,j, k_eta,j and boundary-layer width eps_j (Table A1).

    Returns
    -------
    (delta_a, eta_dot, sigma) : tuple of numpy.ndarray
        Acceleration increment (19a), integrator derivative (19c), sliding variable (19b).
    """
    e, eta = np.asarray(e, float), np.asarray(eta, float)
    sigma = e + k_eta * eta
    s = sat(sigma / eps)
    return -k_a * s, -k_eta * eta + eps * s, sigma


def linear_regime(k_a: float, k_eta: float, eps: float) -> dict[str, float | np.ndarray]:
    """Closed-loop dynamics in the linear range |sigma| <= eps (eqs 23-26).

    With eta' = e and Delta_a = -(k_a/eps)(e + k_eta eta) the error obeys eq (25), whose
    characteristic polynomial is lambda^2 + (k_a/eps) lambda + k_a k_eta/eps (eq 26 with the
    conversion slip in its constant term corrected).

    Returns
    -------
    dict
        ``A`` (2 x 2, state [eta, e]), ``coeffs`` [1, k_a/eps, k_a k_eta/eps], ``omega_n`` (rad/s),
        ``zeta``, ``poles`` (complex array).
    """
    a1 = k_a / eps
    a0 = k_a * k_eta / eps
    wn = math.sqrt(a0)
    return {
        "A": np.array([[0.0, 1.0], [-a0, -a1]]),
        "coeffs": np.array([1.0, a1, a0]),
        "omega_n": wn,
        "zeta": a1 / (2.0 * wn),
        "poles": np.roots([1.0, a1, a0]),
    }


def reaching_margin(k_a: float, k_eta: float, eps: float) -> float:
    """k_a - 2 k_eta eps: the largest disturbance bound D_bar for which eq (20) holds.

    Negative means (20) fails even without disturbance (Table A1's x channel: -4.58 m/s^2).
    """
    return k_a - 2.0 * k_eta * eps


def lipschitz_eps_bound(k_a: float, k_eta: float, lipschitz: float) -> float:
    """Upper bound on eps of eq (22) for asymptotic convergence with a Lipschitz disturbance."""
    L = lipschitz
    return 4.0 * k_eta * k_a / (4.0 * k_eta * L + (L * k_eta + 1.0) ** 2)


@dataclass(frozen=True)
class ControlOutput:
    """What the motion controller computes at one update (all (3,) arrays, order x, y, psi)."""

    force: np.ndarray
    """F* = [F_x (N), F_y (N), M_z (N m)] handed to the allocator (eq 16, or F_r alone without feedback)."""
    feedforward: np.ndarray
    """F_r of eq (14)."""
    delta_a: np.ndarray
    """Acceleration increments Delta_a of eq (19a) (m/s^2, rad/s^2); zero without feedback."""
    error: np.ndarray
    """e_v = v - v_r (eq 15)."""
    sigma: np.ndarray
    """Sliding variables sigma_j of eq (19b)."""
    eta: np.ndarray
    """Integrator states eta_j used in this update (before the integrator step)."""


@dataclass
class SlidingModeController:
    """Speed-tracking controller of eqs (14)-(19) for one vehicle, run at a fixed rate.

    Parameters
    ----------
    params : VehicleParams
        The controller's model (mass, inertia, resistance); gains from ``params.controller``
        unless ``gains`` is given.
    gains : SlidingModeGains, optional
        Override of Table A1's gains.
    feedback : bool
        False gives the feedforward-only controller F = F_r of the paper's Fig. 7.
    linearise : bool
        Use eq (16) (True) or F = F_r + M Delta_a without the g(v) and R(v) corrections.

    Call :meth:`update` once per control period with the measured speed v, the reference v_r
    and its derivative.
    """

    params: VehicleParams
    gains: SlidingModeGains | None = None
    feedback: bool = True
    linearise: bool = True
    eta: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        g = self.gains or self.params.controller
        self.gains = g
        self.k_a = np.array(g.k_a, float)
        self.k_eta = np.array(g.k_eta, float)
        self.eps = np.array(g.epsilon, float)
        p = self.params
        self.mass_matrix = np.array([p.mass_kg, p.mass_kg, p.yaw_inertia_kgm2])
        self._res = BufferedFunction(VehicleModel(p).resistance)
        self.eta = np.array(self.eta, float).reshape(3)
        if np.any(np.abs(self.eta) > self.eps / self.k_eta):
            raise ControlError("initial eta must satisfy |eta_j| <= eps_j / k_eta_j (Proposition 4.1, claim 1)")

    def reset(self) -> None:
        """Zero the integrators (a new manoeuvre)."""
        self.eta = np.zeros(3)

    @staticmethod
    def coriolis(v) -> np.ndarray:
        """g(v) = [-v_y psi', v_x psi', 0] of eq (4)."""
        vx, vy, r = v
        return np.array([-vy * r, vx * r, 0.0])

    def resistance(self, v) -> np.ndarray:
        """R(v) = [R_x, R_y, 0] of Appendix 1 (from :func:`core.vehicle.resistance`)."""
        return self._res(float(v[0]), float(v[1]))[0]

    def feedforward(self, v_r, v_r_dot) -> np.ndarray:
        """F_r = M (g(v_r) + v_r') + R(v_r) (eq 14)."""
        v_r = np.asarray(v_r, float)
        return self.mass_matrix * (self.coriolis(v_r) + np.asarray(v_r_dot, float)) + self.resistance(v_r)

    def update(self, v, v_r, v_r_dot, dt_s: float) -> ControlOutput:
        """One controller update: F* from the measured v, the reference and its derivative.

        The integrator is advanced over ``dt_s`` (exact for the held saturation) after F* is
        computed, so the returned ``eta`` is the one F* used.
        """
        v = np.asarray(v, float).reshape(3)
        v_r = np.asarray(v_r, float).reshape(3)
        f_r = self.feedforward(v_r, v_r_dot)
        e = v - v_r
        eta = self.eta.copy()
        if not self.feedback:
            z = np.zeros(3)
            return ControlOutput(force=f_r, feedforward=f_r, delta_a=z, error=e, sigma=e + self.k_eta * eta, eta=eta)
        delta_a, _, sigma = law(e, eta, self.k_a, self.k_eta, self.eps)
        force = self.mass_matrix * delta_a + f_r
        if self.linearise:
            force = force - self.mass_matrix * (self.coriolis(v_r) - self.coriolis(v)) - self.resistance(v_r) + self.resistance(v)
        if dt_s > 0:
            decay = np.exp(-self.k_eta * dt_s)
            self.eta = decay * eta + (1.0 - decay) * (self.eps / self.k_eta) * sat(sigma / self.eps)
        return ControlOutput(force=force, feedforward=f_r, delta_a=delta_a, error=e, sigma=sigma, eta=eta)
