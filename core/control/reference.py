"""Reference generation for the closed-loop manoeuvres: a path-following speed reference.

The safety paper assumes an HMI that turns the driver's wishes into a generalised speed
reference v_r = [v_x,r, v_y,r, psi_dot_r] (eq 13) with a known derivative, "incorporating
desired reference models for the vehicle transient behaviour" (section 3); its DLC and L90
references were generated offline (ref. [32]). Here a causal path follower plays that role on a
:class:`~core.track.Track`:

1. the car's position is projected on the centre line, (s, n) = ``track.project(x, y)``;
2. a line-of-sight law sets the desired course chi_d = theta(s) - atan(n / L), with the
   look-ahead L = max(L_min, T_la V) (the lateral error decays with time constant ~ T_la);
3. a side-slip policy splits chi_d into heading and body slip (section 6.1):

   * ``zero-slip``  (v_y,r = 0): psi_dot_cmd = V kappa(s+) + k_h wrap(chi_d - beta_r - psi)
     - beta_r', v_cmd = V [cos beta_r, sin beta_r], with beta_r = 0 unless a side-slip window
     is given (``sideslip_rad`` over ``sideslip_window_m``: the L90 "high beta" policy of
     section 6.3, beta_r(s) = beta_peak sin^2 over the window);
   * ``zero-yaw``   (psi_dot_r ~ 0): psi_dot_cmd = k_h wrap(psi_0 - psi) and the translation
     is commanded in the body frame, v_cmd = V [cos lambda, sin lambda], lambda = chi_d(s+) - psi;

4. a first-order reference model v_r' = (v_cmd - v_r) / tau makes the reference smooth and
   gives its exact derivative (the paper's eq 14 needs v_r'); the feedforward terms are
   evaluated at the preview point s+ = s + V tau, which cancels the model's lag on a
   constant-curvature arc.

V = V(s+) comes from a :class:`SpeedProfile`: a constant speed (DLC, section 6.1) or a
point-mass profile with a friction ellipse (:func:`point_mass_profile`, the L90 of section 6.3:
braking into the corner and accelerating out of it with more than 0.5 g combined).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..track import Track
from ..validation import check_positive
from .sliding import ControlError

REAR_SLIP_RULES = ("tyre", "linear")
"""How a followed 4WIM+2WS run's side slip is corrected at a speed scale F != 1 (:mod:`.follow`):
``tyre``, each rear tyre where the magic formula gives F^2 times the optimum's force; ``linear``,
the rear slip angle F^2 alpha_r* (a linear tyre's; the rule until 2026-12-25)."""

POLICIES = ("zero-slip", "zero-yaw", "follow-beta")
"""Side-slip policies: the safety paper's section 6.1 (a side-slip window turns ``zero-slip``
into the high-beta policy of section 6.3), and ``follow-beta``: the side slip beta*(s) of a
minimum-time run (:mod:`.follow`), the zero-slip law with beta_r = beta*(s)."""


def _wrap(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


@dataclass(frozen=True, eq=False)
class SpeedProfile:
    """Speed along the track, V(s), linearly interpolated (clamped at the ends)."""

    s_m: np.ndarray
    """Arc length of the samples, m (increasing)."""
    v_mps: np.ndarray
    """Speed at the samples, m/s (> 0)."""
    label: str = ""
    """How it was made (one line)."""

    def __post_init__(self) -> None:
        s, v = np.asarray(self.s_m, float), np.asarray(self.v_mps, float)
        if s.ndim != 1 or s.shape != v.shape or s.size < 1:
            raise ControlError("speed profile needs matching one-dimensional s_m and v_mps")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(v))) or np.any(v <= 0):
            raise ControlError("speed profile must be finite and positive")
        if s.size > 1 and np.any(np.diff(s) <= 0):
            raise ControlError("speed profile s_m must be strictly increasing")
        object.__setattr__(self, "s_m", s)
        object.__setattr__(self, "v_mps", v)

    def __call__(self, s_m) -> np.ndarray | float:
        if self.s_m.size == 1:
            return float(self.v_mps[0]) if np.ndim(s_m) == 0 else np.full(np.shape(s_m), self.v_mps[0])
        out = np.interp(s_m, self.s_m, self.v_mps)
        return float(out) if np.ndim(s_m) == 0 else out

    @classmethod
    def constant(cls, speed_mps: float) -> SpeedProfile:
        """A constant speed (the DLC of section 6.1 is driven "at constant longitudinal speed")."""
        check_positive(speed_mps, "speed", ControlError)
        return cls(np.array([0.0]), np.array([float(speed_mps)]), label=f"constant {speed_mps:.2f} m/s")


def point_mass_profile(track: Track, v_max_mps: float, a_lat_max_mps2: float, a_accel_max_mps2: float,
                       a_brake_max_mps2: float, *, v_start_mps: float | None = None,
                       v_end_mps: float | None = None) -> SpeedProfile:
    """The fastest point-mass speed profile inside a friction ellipse (forward-backward pass).

    (a_x / a_x,max)^2 + (V^2 kappa / a_y,max)^2 <= 1 with a_x,max = ``a_accel_max`` when speeding
    up and ``a_brake_max`` when slowing down, V <= ``v_max``. Used for the L90 reference.

    Parameters
    ----------
    track : Track
        Its sampled curvature is used.
    v_max_mps, a_lat_max_mps2, a_accel_max_mps2, a_brake_max_mps2 : float
        Speed cap and acceleration limits (positive numbers).
    v_start_mps, v_end_mps : float, optional
        Speeds imposed at the first and last sample (default: free, i.e. ``v_max`` if possible).
    """
    for name, val in (("v_max_mps", v_max_mps), ("a_lat_max_mps2", a_lat_max_mps2),
                      ("a_accel_max_mps2", a_accel_max_mps2), ("a_brake_max_mps2", a_brake_max_mps2)):
        check_positive(val, name, ControlError)
    s = np.asarray(track.s_m, float)
    k = np.abs(np.asarray(track.curvature_1pm, float))
    with np.errstate(divide="ignore"):
        v_lim = np.minimum(v_max_mps, np.sqrt(a_lat_max_mps2 / np.where(k > 0, k, np.nan)))
    v_lim = np.where(np.isfinite(v_lim), v_lim, v_max_mps)
    if v_start_mps is not None:
        v_lim[0] = min(v_lim[0], v_start_mps)
    if v_end_mps is not None:
        v_lim[-1] = min(v_lim[-1], v_end_mps)
    ds = np.diff(s)

    def avail(v, kk, a_max):
        r = (v * v * kk) / a_lat_max_mps2
        return a_max * math.sqrt(max(0.0, 1.0 - r * r))

    v = v_lim.copy()
    for i in range(len(ds)):          # forward: acceleration limit
        a = avail(v[i], max(k[i], k[i + 1]), a_accel_max_mps2)
        v[i + 1] = min(v[i + 1], math.sqrt(v[i] ** 2 + 2.0 * a * ds[i]))
    for i in range(len(ds) - 1, -1, -1):  # backward: braking limit
        a = avail(v[i + 1], max(k[i], k[i + 1]), a_brake_max_mps2)
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * a * ds[i]))
    v = np.maximum(v, 0.5)
    lab = (f"point mass: v <= {v_max_mps:.1f} m/s, a_y <= {a_lat_max_mps2:.2f}, a_x in "
           f"[-{a_brake_max_mps2:.2f}, {a_accel_max_mps2:.2f}] m/s^2 (ellipse)")
    return SpeedProfile(s, v, label=lab)


class TrackTable:
    """A finely resampled copy of a track for fast scalar look-ups near a known position.

    :meth:`core.track.Track.at` and :meth:`~core.track.Track.project` are vectorised and exact but
    cost a few hundred microseconds per scalar call; the path follower needs them every control
    step. The table samples the track once (``Track.at`` on a ``ds_m`` grid, default 5 cm) and
    interpolates linearly: the position error of the chord is below ds^2 kappa / 8 (3e-6 m on a
    10 m radius at 5 cm), the heading error below 1e-12 on arcs (heading is linear in s there).
    """

    def __init__(self, track: Track, ds_m: float = 0.05):
        self.track = track
        L = track.length_m
        n = max(int(math.ceil(L / ds_m)), 2)
        s = np.linspace(0.0, L, n + 1)
        p = track.at(s)
        self.s, self.x, self.y = s, p["x_m"], p["y_m"]
        self.heading, self.curvature = p["heading_rad"], p["curvature_1pm"]
        self.ds = L / n
        self.length = L
        self.closed = track.closed
        self._n = n
        # plain lists for the scalar look-ups (indexing them is several times cheaper than numpy's)
        self._x, self._y = self.x.tolist(), self.y.tolist()
        self._heading, self._curvature = self.heading.tolist(), self.curvature.tolist()

    def lerp(self, arr, s: float) -> float:
        """arr at s in [0, L], linear on the uniform grid (a scalar np.interp without the search)."""
        u = s / self.ds
        i = min(max(int(u), 0), self._n - 1)
        w = u - i
        return float(arr[i] + w * (arr[i + 1] - arr[i]))

    def _wrap_s(self, s: float) -> tuple[float, float]:
        if self.closed:
            lap = math.floor(s / self.length)
            return s - lap * self.length, lap
        return min(max(s, 0.0), self.length), 0.0

    def heading_curvature(self, s: float) -> tuple[float, float]:
        """(heading, curvature) at arc length s (clamped to an open track, periodic on a closed one)."""
        sw, lap = self._wrap_s(s)
        h = self.lerp(self._heading, sw)
        if lap:
            h += lap * (self.heading[-1] - self.heading[0])
        return h, self.lerp(self._curvature, sw)

    def _refine(self, x: float, y: float, s: float, iterations: int = 3) -> tuple[float, float, float]:
        """Newton steps on the tangential error from s: (s, n, remaining tangential error)."""
        for _ in range(iterations):
            xs, ys = self.lerp(self._x, s), self.lerp(self._y, s)
            h, kap = self.lerp(self._heading, s), self.lerp(self._curvature, s)
            dx, dy = x - xs, y - ys
            tang = dx * math.cos(h) + dy * math.sin(h)
            nrm = -dx * math.sin(h) + dy * math.cos(h)
            s = s + tang / max(1.0 - nrm * kap, 0.1)
            s = s % self.length if self.closed else min(max(s, 0.0), self.length)
        xs, ys, h = self.lerp(self._x, s), self.lerp(self._y, s), self.lerp(self._heading, s)
        dx, dy = x - xs, y - ys
        return float(s), float(-dx * math.sin(h) + dy * math.cos(h)), abs(dx * math.cos(h) + dy * math.sin(h))

    def project(self, x: float, y: float, s_guess: float | None = None, window_m: float = 15.0) -> tuple[float, float]:
        """(s, n) of a point near ``s_guess`` (global :meth:`Track.project` without a guess or
        when the nearest sample falls on the edge of the search window).

        With a guess, Newton steps from it come first (a car moves well under a metre per control
        period); only when they do not settle (tangential error above 1 mm, or a jump beyond the
        window) is the nearest sample searched within ``window_m`` of the guess.
        """
        if s_guess is None:
            s0, n0 = self.track.project(x, y)
            return float(s0), float(n0)
        g = self._wrap_s(s_guess)[0]
        s, n, res = self._refine(x, y, g)
        jump = abs(math.remainder(s - g, self.length)) if self.closed else abs(s - g)
        if res < 1e-3 and jump < 0.5 * window_m and abs(n) < window_m:
            return s, n
        n_pts = self.s.size
        k = int(round(g / self.ds))
        w = int(math.ceil(window_m / self.ds))
        if self.closed:
            idx = np.arange(k - w, k + w + 1) % (n_pts - 1)
        else:
            idx = np.arange(max(k - w, 0), min(k + w, n_pts - 1) + 1)
        d2 = (self.x[idx] - x) ** 2 + (self.y[idx] - y) ** 2
        j = int(np.argmin(d2))
        if (j == 0 and idx[0] != 0) or (j == idx.size - 1 and idx[-1] != n_pts - 1):
            return self.project(x, y, None)
        s, n, _ = self._refine(x, y, float(self.s[int(idx[j])]))
        return s, n


@dataclass(frozen=True)
class ReferenceOptions:
    """Tuning of the path-following reference (our design; the paper gives none)."""

    policy: str = "zero-slip"
    """``zero-slip`` (v_y,r = 0) or ``zero-yaw`` (psi_dot_r ~ 0), section 6.1; ``follow-beta``
    (beta_r = a run's beta*(s), needs the reference's ``beta_profile``)."""
    lookahead_time_s: float = 1.2
    """T_la: the line-of-sight look-ahead is L = max(L_min, T_la V). 1.2 s (with k_h = 2/s) was
    chosen on the rich plant (:mod:`core.plant`): with 0.8 s and 4/s the 4WS car's side slip
    peaked at 11.9 deg on the mu = 0.35 DLC at 80 km/h (estimate 1.0), 8.6 deg with these; the
    high-friction runs track as before (docs/closedloop.md)."""
    lookahead_min_m: float = 5.0
    """L_min, m."""
    heading_gain_1ps: float = 2.0
    """k_h: heading (zero-slip) or yaw-hold (zero-yaw) gain, 1/s."""
    model_time_constant_s: float = 0.1
    """tau of the first-order reference model v_r' = (v_cmd - v_r) / tau."""
    sideslip_rad: float = 0.0
    """beta_peak of the side-slip window (zero-slip policy only); negative = nose into a left corner."""
    sideslip_window_m: tuple[float, float] | None = None
    """(s_0, s_1) of the side-slip window, m; beta_r = beta_peak sin^2(pi (s - s_0)/(s_1 - s_0))."""
    rear_slip_rule: str = "tyre"
    """Following a 4WIM+2WS run at F != 1 (``follow-beta``): ``tyre`` puts each rear tyre where it gives
    F^2 times the optimum's force on the rising branch of its curve, ``linear`` at F^2 times the
    optimum's slip angle (:data:`REAR_SLIP_RULES`, :func:`.follow.rear_slip_angle_at_scale`)."""

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ControlError(f"unknown side-slip policy {self.policy!r}; choose one of: {', '.join(POLICIES)}")
        if self.rear_slip_rule not in REAR_SLIP_RULES:
            raise ControlError(f"unknown rear slip rule {self.rear_slip_rule!r}; choose one of: {', '.join(REAR_SLIP_RULES)}")
        for name in ("lookahead_time_s", "lookahead_min_m", "heading_gain_1ps", "model_time_constant_s"):
            check_positive(getattr(self, name), f"reference option {name}", ControlError)
        if not (math.isfinite(self.sideslip_rad) and abs(self.sideslip_rad) < math.radians(60)):
            raise ControlError(f"sideslip_rad must be finite and below 60 degrees, got {self.sideslip_rad!r}")
        if self.sideslip_window_m is not None:
            s0, s1 = self.sideslip_window_m
            if not (math.isfinite(s0) and math.isfinite(s1) and s1 > s0):
                raise ControlError(f"sideslip_window_m must be (s0, s1) with s1 > s0, got {self.sideslip_window_m!r}")
            if self.policy != "zero-slip":
                raise ControlError("a side-slip window needs the zero-slip policy")

    def beta(self, s: float) -> tuple[float, float]:
        """(beta_r(s), d beta_r / ds) of the side-slip window."""
        if self.sideslip_window_m is None or self.sideslip_rad == 0.0:
            return 0.0, 0.0
        s0, s1 = self.sideslip_window_m
        if not s0 < s < s1:
            return 0.0, 0.0
        w = math.pi / (s1 - s0)
        ph = w * (s - s0)
        return self.sideslip_rad * math.sin(ph) ** 2, self.sideslip_rad * w * math.sin(2.0 * ph)


@dataclass(frozen=True)
class ReferenceSample:
    """The reference at one control instant."""

    v_r: np.ndarray
    """[v_x,r, v_y,r, psi_dot_r] (eq 13), m/s, m/s, rad/s."""
    v_r_dot: np.ndarray
    """Its time derivative (exact for the reference model)."""
    v_cmd: np.ndarray
    """The path follower's command before the reference model."""
    s_m: float
    """Projection of the CoG on the centre line, m."""
    n_m: float
    """Lateral offset of the CoG from the centre line, m (positive left)."""
    heading_error_rad: float
    """psi - theta(s)."""
    speed_target_mps: float
    """V(s+)."""
    beta_r_rad: float
    """Reference side-slip of the policy at s+."""


class PathFollowingReference:
    """Causal generator of v_r and v_r' along a track (see the module docstring).

    Parameters
    ----------
    track : Track
    speed : SpeedProfile
    options : ReferenceOptions
    beta_profile : callable, optional
        s -> (beta_r(s), d beta_r / ds) for the ``follow-beta`` policy (required by it, e.g.
        :meth:`core.control.follow.RunReference.beta`).
    """

    def __init__(self, track: Track, speed: SpeedProfile, options: ReferenceOptions | None = None,
                 beta_profile=None):
        self.track = track
        self.speed = speed
        self.options = options or ReferenceOptions()
        if self.options.policy == "follow-beta" and beta_profile is None:
            raise ControlError("the follow-beta policy needs a run to follow (a beta profile)")
        self.beta_profile = beta_profile if self.options.policy == "follow-beta" else self.options.beta
        self.table = TrackTable(track)
        self.v_r: np.ndarray | None = None
        self.psi0 = 0.0
        self._s_last: float | None = None

    def reset(self, psi_rad: float) -> None:
        """Forget the reference-model state; the zero-yaw policy holds ``psi_rad``."""
        self.v_r = None
        self.psi0 = float(psi_rad)
        self._s_last = None

    def project(self, x_m: float, y_m: float) -> tuple[float, float]:
        """(s, n) of the CoG, searched near the previous projection."""
        s, n = self.table.project(x_m, y_m, self._s_last)
        self._s_last = s
        return s, n

    def _clamp(self, s: float) -> float:
        if self.track.closed:
            return s
        return min(max(s, 0.0), self.track.length_m)

    def command(self, x_m: float, y_m: float, psi_rad: float, s_hint: tuple[float, float] | None = None) -> tuple:
        """The path follower's raw command v_cmd at a pose (before the reference model)."""
        o = self.options
        s, n = self.project(x_m, y_m) if s_hint is None else s_hint
        V = float(self.speed(s))
        s_plus = self._clamp(s + V * o.model_time_constant_s)
        V = float(self.speed(s_plus))
        th = self.table.heading_curvature(s)[0]
        th_plus, kap_plus = self.table.heading_curvature(s_plus)
        L = max(o.lookahead_min_m, o.lookahead_time_s * V)
        los = -math.atan(n / L)
        beta, dbeta_ds = self.beta_profile(s_plus)
        if o.policy != "zero-yaw":  # zero-slip, with a side-slip window or a run's beta*(s)
            psi_d = th + los - self.beta_profile(s)[0]
            r_cmd = V * kap_plus - V * dbeta_ds + o.heading_gain_1ps * _wrap(psi_d - psi_rad)
            v_cmd = np.array([V * math.cos(beta), V * math.sin(beta), r_cmd])
        else:  # zero-yaw
            lam = _wrap(th_plus + los - psi_rad)
            r_cmd = o.heading_gain_1ps * _wrap(self.psi0 - psi_rad)
            v_cmd = np.array([V * math.cos(lam), V * math.sin(lam), r_cmd])
        return v_cmd, s, n, _wrap(psi_rad - th), V, beta

    def update(self, x_m: float, y_m: float, psi_rad: float, dt_s: float,
               s_hint: tuple[float, float] | None = None) -> ReferenceSample:
        """The reference at the current pose; advances the reference model by ``dt_s``.

        Parameters
        ----------
        x_m, y_m, psi_rad : float
            World pose of the CoG.
        dt_s : float
            Time to the next update (the reference model is advanced exactly for a held command).
        s_hint : (s, n), optional
            A projection already computed by the caller.
        """
        v_cmd, s, n, e_psi, V, beta = self.command(x_m, y_m, psi_rad, s_hint)
        if self.v_r is None:
            self.v_r = v_cmd.copy()
        tau = self.options.model_time_constant_s
        v_r = self.v_r.copy()
        v_r_dot = (v_cmd - v_r) / tau
        if dt_s > 0:
            self.v_r = v_cmd + (v_r - v_cmd) * math.exp(-dt_s / tau)
        return ReferenceSample(v_r=v_r, v_r_dot=v_r_dot, v_cmd=v_cmd, s_m=s, n_m=n, heading_error_rad=e_psi,
                               speed_target_mps=V, beta_r_rad=beta)
