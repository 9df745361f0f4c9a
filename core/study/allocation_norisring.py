"""Open-loop evaluation of the allocators along a lap (safety paper section 5.6, Figs 4-6).

The paper feeds each allocator a reference F* and speed profile along the Norisring and reports
the mean and maximum allocation errors in F_x, F_y and M_z and the computing time, in three cases
(Fig. 4): ``normal`` driving (accelerations below 0.5 g), ``limit`` driving (the minimum-time lap)
and ``unfeasible`` driving (1.5 times the minimum-time forces). It does not state how the errors
are normalised; here each error is reported as a percentage of the case's largest |F*_k| over the
lap for that component k (F_x, F_y, M_z), and F_x, F_y also as a percentage of m g.

References (:class:`Reference`):

* :func:`reference_from_trajectory`: a minimum-time lap from ``core.mintime`` (the ``limit`` case);
  F* = B F_xy of the lap's tyre forces, speeds and yaw rate from the lap.
* :func:`pointmass_reference`: a quasi-steady point-mass lap on the centre line (friction circle
  mu m g, drive limit 4 min(T/r, P/v), drag), for development and as a fallback; physically
  consistent (F* - R = m a along the path), but not bound by the two-track model's load transfer.

Cases (:func:`make_case`): ``limit`` is the reference itself; ``normal`` drives the same path at
speeds scaled by k (accelerations and yaw acceleration by k^2, k^2 = 0.5 g / max|a|, side slip
angle unchanged): F* = k^2 (F*_ref - R(v)) + R(k v); ``unfeasible`` is 1.5 F*_ref at the
reference speeds, as in the paper.

The allocators run here as the paper poses them, with the drive limit on the body-frame F_x,i
(its eq A4, W(delta) ~ I): :data:`PAPER_DRIVE_BOUND`, which every caller of this study passes
(docs/allocation.py, ``torquelab allocation-bench``); the library's default bounds the wheel-frame
longitudinal force whose torque the motor gives (:mod:`core.allocation.model`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..allocation import make_allocator
from ..allocation.base import Allocator
from ..allocation.types import AllocationError, VehicleState
from ..mintime import Scenario, solve
from ..params import VehicleParams
from ..powertrain import limit_set
from ..track import load_track
from ..vehicle import VehicleModel

CASES = ("normal", "limit", "unfeasible")
"""The three test cases of the paper's Fig. 4."""

NORMAL_G = 0.5
"""Peak acceleration of the ``normal`` case, in g (paper: "lower than 0.5 g")."""
UNFEASIBLE_FACTOR = 1.5
"""Scaling of the ``unfeasible`` case (paper: F* = 1.5 F*_min-time)."""
PAPER_DRIVE_BOUND = "body"
"""The allocators' ``drive_bound`` in this study: the paper's eq (A4), F_x,i <= min(T/r, P/v_x)
(:data:`core.allocation.model.DRIVE_BOUNDS`)."""


@dataclass(frozen=True, eq=False)
class Reference:
    """A demanded generalised force and a vehicle state per sample along a lap."""

    label: str
    """What it is (``norisring mintime limit``, ...)."""
    source: str
    """``mintime`` or ``pointmass``."""
    case: str
    """``limit`` (the reference itself), ``normal`` or ``unfeasible``."""
    t_s: np.ndarray
    """Time of each sample."""
    s_m: np.ndarray
    """Distance along the track."""
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    yaw_rate_radps: np.ndarray
    fstar: np.ndarray
    """F* = [F_x, F_y, M_z] per sample, (N, 3) in N, N, N m."""
    mu: float
    """Friction estimate given to the allocators."""
    info: dict = field(default_factory=dict)
    """Provenance (lap time, scaling factors, solver status, ...)."""

    @property
    def n_samples(self) -> int:
        return int(self.fstar.shape[0])

    def state(self, i: int) -> VehicleState:
        return VehicleState(float(self.vx_mps[i]), float(self.vy_mps[i]), float(self.yaw_rate_radps[i]), self.mu)


def _resistance(params: VehicleParams, vx, vy) -> np.ndarray:
    """R(v) per sample (N, 3), from core.vehicle."""
    vx, vy = np.asarray(vx, float), np.asarray(vy, float)
    f = VehicleModel(params).resistance.map(vx.size)
    return np.asarray(f(vx.reshape(1, -1), vy.reshape(1, -1))).T


def reference_from_trajectory(traj, params: VehicleParams, *, mu: float | None = None, label: str | None = None) -> Reference:
    """The ``limit`` reference from a lap (a :class:`core.trajectory.Trajectory`): F* = B F_xy of its tyres."""
    fstar = np.column_stack([traj["fx_n"], traj["fy_n"], traj["mz_nm"]]).astype(float)
    mu_v = params.mu_max if mu is None else float(mu)
    sc = traj.scenario or {}
    info = {"lap_time_s": float(traj.duration_s), "status": traj.stats.status, "scenario": sc,
            "n_samples": traj.n_samples}
    return Reference(label or (traj.label or "trajectory"), "mintime", "limit", np.asarray(traj["t_s"], float),
                     np.asarray(traj["s_m"], float), np.asarray(traj["vx_mps"], float), np.asarray(traj["vy_mps"], float),
                     np.asarray(traj["yaw_rate_radps"], float), fstar, mu_v, info)


def pointmass_reference(track, params: VehicleParams, *, mu: float | None = None, limits: str = "motors",
                        ds_m: float = 3.0, v_max_mps: float = 90.0) -> Reference:
    """Quasi-steady point-mass lap on the centre line of a closed track (the development reference).

    Forward/backward passes of v(s) with the tyre force inside the circle mu m g (shared by the
    centripetal m v^2 kappa), drive force 4 min(T/r, P/v), resistance R(v) from core.vehicle, over
    two laps so the closed lap is periodic. Then a_x = v dv/ds, F* = (m a_x + R_x, m v^2 kappa,
    I_z v d(v kappa)/ds), v_y = 0, r = v kappa.
    """
    p = params
    mu_v = p.mu_max if mu is None else float(mu)
    tr = track.resample(ds_m)
    n = tr.s_m.size
    ds = tr.length_m / n
    kappa = np.asarray(tr.curvature_1pm, float)
    m, g = p.mass_kg, p.gravity_mps2
    lim = limit_set(limits, p)
    fdrive_t = math.inf if lim.torque_max_nm is None else 4 * lim.torque_max_nm / p.wheel_radius_m
    pw = math.inf if lim.power_max_w is None else 4 * lim.power_max_w
    vm = VehicleModel(p)

    def res_x(v):
        return float(np.asarray(vm.resistance(v, 0.0))[0, 0])

    fmax = mu_v * m * g
    v_lim = np.minimum(np.sqrt(fmax / (m * np.maximum(np.abs(kappa), 1e-9))), v_max_mps)
    kk = np.concatenate([kappa, kappa])
    vl = np.concatenate([v_lim, v_lim])
    v = vl.copy()
    for _ in range(2):
        for i in range(2 * n - 1):              # forward: traction
            lat = m * v[i] ** 2 * abs(kk[i])
            avail = math.sqrt(max(fmax ** 2 - lat ** 2, 0.0))
            fx = min(avail, fdrive_t, pw / max(v[i], 1.0))
            a = (fx - res_x(v[i])) / m
            v[i + 1] = min(v[i + 1], math.sqrt(max(v[i] ** 2 + 2 * ds * a, 0.0)), vl[i + 1])
        v[0] = min(v[0], v[n])
        for i in range(2 * n - 1, 0, -1):        # backward: braking
            lat = m * v[i] ** 2 * abs(kk[i])
            avail = math.sqrt(max(fmax ** 2 - lat ** 2, 0.0))
            a = (avail + res_x(v[i])) / m
            v[i - 1] = min(v[i - 1], math.sqrt(v[i] ** 2 + 2 * ds * a))
        v[n:] = np.minimum(v[n:], v[:n])
    v = v[:n]
    vn = np.roll(v, -1)
    ax = (vn ** 2 - v ** 2) / (2 * ds)                      # a_x over step i -> i+1
    r = v * kappa
    rdot = v * (np.roll(r, -1) - r) / ds
    res = _resistance(p, v, np.zeros(n))
    fstar = np.column_stack([m * ax + res[:, 0], m * v ** 2 * kappa + res[:, 1], p.yaw_inertia_kgm2 * rdot])
    t = np.concatenate([[0.0], np.cumsum(2 * ds / (v[:-1] + vn[:-1]))])
    lap_time = float(t[-1] + 2 * ds / (v[-1] + vn[-1]))
    info = {"lap_time_s": lap_time, "ds_m": ds, "limits": limits, "v_min_mps": float(v.min()), "v_max_mps": float(v.max())}
    return Reference(f"{tr.name} point-mass", "pointmass", "limit", t, np.asarray(tr.s_m, float), v, np.zeros(n), r,
                     fstar, mu_v, info)


def make_case(ref: Reference, case: str, params: VehicleParams, *, normal_g: float = NORMAL_G,
              factor: float = UNFEASIBLE_FACTOR) -> Reference:
    """The ``normal``, ``limit`` or ``unfeasible`` case derived from a ``limit`` reference (see module doc)."""
    if case not in CASES:

        raise AllocationError(f"unknown case {case!r}; choose one of: {', '.join(CASES)}")
    if ref.case != "limit":

        raise AllocationError("cases are derived from a 'limit' reference")
    if case == "limit":
        return ref
    if case == "unfeasible":
        return Reference(ref.label.replace("limit", "unfeasible"), ref.source, case, ref.t_s, ref.s_m, ref.vx_mps, ref.vy_mps,
                         ref.yaw_rate_radps, factor * ref.fstar, ref.mu, dict(ref.info, factor=factor))
    m, g = params.mass_kg, params.gravity_mps2
    res = _resistance(params, ref.vx_mps, ref.vy_mps)
    inertial = ref.fstar - res                                  # M (v' + g(v)), the inertial part
    a_peak = float(np.max(np.hypot(inertial[:, 0], inertial[:, 1]))) / m
    k2 = min(1.0, normal_g * g / a_peak)
    k = math.sqrt(k2)
    vx, vy, r = k * ref.vx_mps, k * ref.vy_mps, k * ref.yaw_rate_radps
    fstar = k2 * inertial + _resistance(params, vx, vy)
    t = ref.t_s / k
    return Reference(ref.label.replace("limit", "normal"), ref.source, "normal", t, ref.s_m, vx, vy, r, fstar, ref.mu,
                     dict(ref.info, speed_scale=k, accel_scale=k2, peak_accel_g=k2 * a_peak / g))


@dataclass(frozen=True, eq=False)
class EvalResult:
    """One allocator on one case: per-sample results and the summary of the paper's Figs 5-6."""

    allocator: str
    case: str
    backend: str
    residual: np.ndarray
    """z = F* - B F_xy per sample (N, 3)."""
    achieved: np.ndarray
    """B F_xy per sample (N, 3)."""
    f_xy: np.ndarray
    """Per-wheel forces per sample (N, 8), order of eq (2)."""
    friction_use: np.ndarray
    """(N, 4)."""
    steer_rad: np.ndarray
    """Steers after inversion (N, 4)."""
    torque_nm: np.ndarray
    """Torques after inversion (N, 4)."""
    solve_s: np.ndarray
    """Wall time of each allocation call (without inversion)."""
    status: np.ndarray
    """Status string per sample."""
    iterations: np.ndarray
    """Solver iterations per sample."""
    summary: dict
    """See :func:`summarize`."""


def summarize(fstar: np.ndarray, residual: np.ndarray, solve_s: np.ndarray, status, params: VehicleParams,
              friction_use: np.ndarray | None = None) -> dict:
    """Mean and max errors (% of the case's largest |F*_k|, and % of m g for F_x, F_y) and compute times."""
    mg = params.mass_kg * params.gravity_mps2
    scale = np.max(np.abs(fstar), axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    err = np.abs(residual)
    pct = 100 * err / scale
    names = ("fx", "fy", "mz")
    us = 1e6 * np.asarray(solve_s)
    st, cnt = np.unique(np.asarray(status), return_counts=True)
    out = {
        "n_samples": int(fstar.shape[0]),
        "scale": {k: float(v) for k, v in zip(names, scale)},
        "mean_error": {k: float(np.mean(pct[:, j])) for j, k in enumerate(names)},
        "max_error": {k: float(np.max(pct[:, j])) for j, k in enumerate(names)},
        "mean_error_mg": {k: float(100 * np.mean(err[:, j]) / mg) for j, k in enumerate(names[:2])},
        "max_error_mg": {k: float(100 * np.max(err[:, j]) / mg) for j, k in enumerate(names[:2])},
        "solve_us_mean": float(np.mean(us)), "solve_us_median": float(np.median(us)),
        "solve_us_p99": float(np.percentile(us, 99)), "solve_us_max": float(np.max(us)),
        "status_counts": {str(k): int(v) for k, v in zip(st, cnt)},
    }
    if friction_use is not None:
        out["max_friction_use"] = float(np.max(friction_use))
        out["samples_friction_use_above_1"] = int(np.sum(np.max(friction_use, axis=1) > 1 + 1e-6))
    return out


def evaluate(allocator: Allocator, ref: Reference, *, invert: bool = True, progress=None) -> EvalResult:
    """Run ``allocator`` along the reference (in order, as a controller would: warm starts carry over)."""
    n = ref.n_samples
    res = np.empty((n, 3))
    ach = np.empty((n, 3))
    fxy = np.empty((n, 8))
    fu = np.empty((n, 4))
    steer = np.full((n, 4), np.nan)
    torque = np.full((n, 4), np.nan)
    ts = np.empty(n)
    its = np.zeros(n, dtype=int)
    status = []
    allocator.reset()
    for i in range(n):
        a = allocator.allocate(ref.fstar[i], ref.state(i), invert=invert)
        res[i], ach[i], fxy[i], fu[i], ts[i] = a.residual, a.achieved, a.f_xy, a.friction_use, a.solve_time_s
        if a.commands is not None:
            steer[i], torque[i] = a.commands.steer_rad, a.commands.torque_nm
        its[i] = a.iterations
        status.append(a.status)
        if progress is not None and (i % 100 == 0 or i == n - 1):
            progress(i + 1, n)
    st = np.array(status)
    summ = summarize(ref.fstar, res, ts, st, allocator.params, fu)
    summ["iter_median"] = float(np.median(its))
    summ["iter_max"] = int(its.max())
    backend = getattr(allocator, "backend_name", "clarabel" if allocator.name == "socp" else "none")
    return EvalResult(allocator.name, ref.case, backend, res, ach, fxy, fu, steer, torque, ts, st, its, summ)


def error_against_n(ref: Reference, params: VehicleParams, ns=(4, 6, 8, 12, 16, 24, 32, 64), *,
                    socp_result: EvalResult | None = None, polygon: str = "inscribed", **options) -> list[dict]:
    """QP(N) against the exact circle (the SOCP) along a case: for each N the mean and max of
    |B F_xy(QP(N)) - B F_xy(SOCP)| (% of the case's largest |F*_k|), QP(N)'s own errors, its
    worst friction use and its compute time."""

    options.setdefault("drive_bound", PAPER_DRIVE_BOUND)
    if socp_result is None:
        socp_result = evaluate(make_allocator("socp", params, **options), ref, invert=False)
    scale = np.max(np.abs(ref.fstar), axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    rows = []
    for n_sides in ns:
        t0 = time.perf_counter()
        r = evaluate(make_allocator(f"qp{n_sides}", params, polygon=polygon, **options), ref, invert=False)
        gap = 100 * np.abs(r.achieved - socp_result.achieved) / scale
        rows.append({
            "n": int(n_sides), "polygon": polygon,
            "analytic_loss_pct": 100 * (1 - math.cos(math.pi / n_sides)) if polygon == "inscribed" else 0.0,
            "gap_mean": {k: float(np.mean(gap[:, j])) for j, k in enumerate(("fx", "fy", "mz"))},
            "gap_max": {k: float(np.max(gap[:, j])) for j, k in enumerate(("fx", "fy", "mz"))},
            "mean_error": r.summary["mean_error"], "max_error": r.summary["max_error"],
            "max_friction_use": r.summary["max_friction_use"], "solve_us_median": r.summary["solve_us_median"],
            "wall_s": time.perf_counter() - t0,
        })
    return rows


def lap_reference(params: VehicleParams, *, track: str = "norisring", source: str = "mintime", ds_m: float = 3.0,
                  limits: str = "motors", powertrain: str = "4wim-2ws", progress=None, cache: bool = True,
                  cancel=None) -> Reference:
    """The ``limit`` reference of a closed track: its minimum-time lap (``source="mintime"``, solved by
    core.mintime or read from its cache) or the quasi-steady point-mass lap (``source="pointmass"``).

    The minimum-time lap is solved for ``params`` (its Table A1 car with 777 N m / 36 kW motors
    under ``limits="motors"``) with the ``powertrain`` the minimum-time problem supports
    (4WIM + 2WS by default); every allocator's car (four torques, four steers) can produce its
    tyre forces, so its F* is a feasible demand right at the limit. ``progress`` and ``cancel`` go to
    the solve (a cancelled solve is an :class:`AllocationError`).
    """

    if source == "pointmass":
        tr = load_track(track)
        if not tr.closed:
            raise AllocationError(f"track {track!r} is not a closed lap")
        return pointmass_reference(tr, params, limits=limits, ds_m=ds_m)
    if source != "mintime":
        raise AllocationError(f"unknown reference source {source!r}; choose mintime or pointmass")

    sc = Scenario(track=track, vehicle=params, powertrain=powertrain, limits=limits, ds_m=ds_m)
    if not sc.is_closed():
        raise AllocationError(f"track {track!r} is not a closed lap")
    traj = solve(sc, progress=progress, cache=cache, cancel=cancel)
    if traj.stats.status not in ("solved", "acceptable"):
        raise AllocationError(f"the {track} minimum-time lap did not solve ({traj.stats.status}: {traj.stats.message})")
    return reference_from_trajectory(traj, params, label=f"{track} mintime {powertrain} {limits} limit")
