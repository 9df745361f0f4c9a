"""A closed-loop reference built from a minimum-time run: drive the optimum.

The minimum-time OCP (mintime eq 20, :mod:`core.mintime`) gives the fastest racing line and speed
profile of a car on a track; the safety paper's closed loop (sections 3-4, :mod:`core.closedloop`)
follows a path at a speed profile with a side-slip policy. :func:`build_reference` joins them:

* **the path** is the run's racing line, the CoG positions (x, y) at its nodes, fitted as a
  :class:`~core.track.Track` of its own (:meth:`Track.from_points`, smoothing length
  :data:`LINE_SMOOTHING_M`) so the line-of-sight follower of :mod:`.reference` measures the path
  error against the line and reads the line's own curvature;
* **the speed** is the run's speed |v|(s) along the line, times ``speed_scale`` F (0 < F <= 1.2);
* **the side slip** is the run's beta(s) = atan(v_y / v_x): the third policy ``follow-beta`` of
  :data:`.reference.POLICIES` (beside zero-slip and zero-yaw) asks for v_cmd = V [cos beta,
  sin beta] and psi_dot_cmd = V kappa_line - V beta' + heading feedback, which is the run's own
  yaw rate when the car is on the line at scale 1 (the course rate V kappa of a path equals
  psi_dot + beta_dot);
  for a car whose rear steers are fixed at zero (``4wim-2ws``, ``rear_steer_zero``) at F != 1 it
  is corrected so the rear tyres keep the share of their grip the slower run needs: with zero
  rear steer the rear slip angle is alpha_r = l_r r / v_x - beta (mintime eq 6), fixed by the
  side slip and the path (r / v = the curvature, the same at any F), so driving the optimum's
  beta* at F < 1 would keep the rear at the optimum's slip angle and lateral force while the
  lateral acceleration is only F^2 times the optimum's. The reference is therefore
  beta_r = beta* + alpha_r* - alpha_r(F), with alpha_r* the run's rear slip angle and alpha_r(F)
  the slip angle at which each rear tyre gives F^2 times the optimum's force (the mean of the two
  rear wheels, :func:`rear_slip_angle_at_scale`): the optimum's theoretical slip vector (eq 7)
  scaled along its own direction until the magic formula (eqs 8-9) gives F^2 times its force, on
  the curve's rising branch. In the tyre's linear range that is F^2 alpha_r*; at the limit it is
  much less: the Norisring optimum enters its hairpin with the rear tyres at 14-15 deg, past the
  peak (12 deg at kappa = 0), where 0.81 of the force (F = 0.9) needs 5 deg, not the 12 deg of
  F^2 alpha_r*. F = 1 drives the optimum's own beta*. A four-steer car needs no such
  correction (its rear steer sets the rear slip angle);
* **the start** is the run's state at s = 0 with every speed scaled by F (a flying lap on a
  closed track, the run's entry on an open one), its v_y set by the reference's side slip there.

The run's demanded force F*(s) is *not* added as feedforward: eq (14)'s F_r = M (g(v_r) + v_r') +
R(v_r) computed from this reference is already the force that keeps the car on the line at the
reference speed (and it scales with F, which the run's F* does not), so F* would only repeat it
with the reference model's lag removed at scale 1 and be wrong at any other scale.

The run also carries its time t*(s), so a closed-loop sample at line position s has a time gap
t - t*(s) to the optimum (:meth:`RunReference.optimum_time_at`).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..paths import ASSETS_DIR
from ..track import Track, TrackError
from ..trajectory import Trajectory, TrajectoryError
from ..validation import is_number, is_positive
from .reference import REAR_SLIP_RULES, SpeedProfile, TrackTable
from .sliding import ControlError

SPEED_SCALE_MAX = 1.2
"""Largest speed scale F accepted: (0, 1.2]."""
LINE_SMOOTHING_M = 1.0
"""Smoothing length l of the racing line's spline fit, m (it passes within a few cm of the nodes)."""
LINE_DS_M = 0.5
"""Sample spacing of the racing-line track, m."""
RUN_ON_TRACK_TOL_M = 0.5
"""A run whose racing line is more than this far from where its (s, n) put it on the track was
solved on another track (or another version of it)."""
OK_RUN_STATUSES = ("solved", "acceptable")
"""Solver statuses of a run that may be followed (a failed or cancelled solve is not an optimum)."""
EXAMPLES_DIR = ASSETS_DIR / "examples"
"""Where bundled runs live (``hairpin-optimal`` names ``assets/examples/hairpin-optimal.npz``)."""


class FollowError(ControlError):
    """A run that cannot be followed, or a bad speed scale (one-line message)."""


def check_speed_scale(speed_scale) -> float:
    """``speed_scale`` as a float in (0, :data:`SPEED_SCALE_MAX`], else :class:`FollowError`."""
    if not is_number(speed_scale) or not 0.0 < speed_scale <= SPEED_SCALE_MAX:
        raise FollowError(f"speed scale must be in (0, {SPEED_SCALE_MAX:g}], got {speed_scale!r}")
    return float(speed_scale)


def load_run(name_or_path: str | Path) -> Trajectory:
    """A run by file (``RUN.npz``) or by the name of a bundled run (``hairpin-optimal``)."""
    p = Path(name_or_path)
    if p.suffix != ".npz":
        p = p.with_suffix(".npz")
    if not p.exists() and (EXAMPLES_DIR / p.name).exists() and p.parent == Path("."):
        p = EXAMPLES_DIR / p.name
    try:
        return Trajectory.load(p)
    except TrajectoryError as exc:
        raise FollowError(f"cannot follow {name_or_path}: {exc}") from None


def check_run(run: Trajectory, where: str = "run") -> None:
    """Raise :class:`FollowError` unless ``run`` is a successful minimum-time solve."""
    sc = run.scenario or {}
    kind = sc.get("kind")
    if kind != "mintime":
        raise FollowError(f"{where} is not a minimum-time run (kind {kind!r}); follow a `torquelab solve` result")
    if run.stats.status not in OK_RUN_STATUSES:
        raise FollowError(f"{where}: its solve ended {run.stats.status!r} ({run.stats.message}); only an optimum can be followed")
    if not sc.get("track"):
        raise FollowError(f"{where} does not name its track")
    if not is_positive(run.duration_s):  # every time 0: the comparison with it divided by zero (a traceback)
        raise FollowError(f"{where}: its times span {run.duration_s!r} s; a minimum-time run takes a positive time")


def scenario_defaults(run: Trajectory, where: str = "run") -> dict:
    """The closed-loop settings a run implies: its track, vehicle, powertrain, limit set, friction and
    motor faults.

    A run solved with motor faults (``Scenario.faults``: ``rl:lost``, ``fr:derated:0.5``, limits for the
    whole run) is driven by the same car: the faults act from t = 0 (``rl:lost@0``) and the allocator
    knows them from the start (``fault_detect_s`` 0), as the optimum was planned with them.

    A ``4wim-2ws`` run is driven with the rear steers fixed at zero (the allocators' rear forces
    on their combined-slip curves, :mod:`core.allocation.rear`); a ``4wim-4ws`` run with four
    free steers. A run of a powertrain the closed loop cannot drive (``axle-diff``) is refused.
    """
    check_run(run, where)
    sc = run.scenario
    mu = run.friction_coefficient()
    powertrain = str(sc.get("powertrain") or "4wim-2ws")
    from ..allocation.rear import POWERTRAIN_REAR_STEER

    if powertrain not in POWERTRAIN_REAR_STEER:
        raise FollowError(f"{where}: a {powertrain} run cannot be driven in closed loop (the allocators command "
                          f"each wheel's torque); solve it with one of: {', '.join(POWERTRAIN_REAR_STEER)}")
    out = {"track": str(sc["track"]), "vehicle": str(sc.get("vehicle") or "mintime2014"),
           "limits": str(sc.get("limits") or "friction"), "mu_true": float(mu), "mu_estimate": float(mu),
           "powertrain": powertrain}
    faults = tuple(str(f) for f in (sc.get("faults") or ()))
    if faults:  # the run's car has these motor faults for the whole run, planned with: the allocator knows them
        out["faults"] = tuple(f"{f}@0" for f in faults)
        out["fault_detect_s"] = 0.0
    return out


@dataclass(frozen=True, eq=False)
class RunReference:
    """What the closed loop follows when it drives a minimum-time run (see the module docstring)."""

    line: Track
    """The racing line as a track (arc length along the line; widths: the road edges from the line)."""
    speed: SpeedProfile
    """V(s_line): the run's speed times ``speed_scale``, m/s."""
    beta_s_m: np.ndarray
    """Line positions of the side-slip samples, m (increasing)."""
    beta_rad: np.ndarray
    """The reference side slip at ``beta_s_m``, rad: the run's atan(v_y / v_x), corrected for a
    zero rear steer at F != 1 (see the module docstring)."""
    optimum_time_s: np.ndarray
    """The run's time t*(s) at ``beta_s_m``, s (0 at the start)."""
    speed_scale: float
    """F: the reference speed is F times the optimum's."""
    initial_state: dict
    """The run's state at s = 0 with speeds times F, by the blocks of :data:`core.plant.LAYOUT`
    (``vx``, ``vy``, ``r``, ``omega`` (4), ``x``, ``y``, ``psi``)."""
    road: Track
    """The road the run was solved on (for the road-edge checks)."""
    run_label: str
    """Label of the followed run."""
    run_time_s: float
    """The optimum's manoeuvre time (whole lap or manoeuvre), s."""

    @property
    def closed(self) -> bool:
        """True for a flying lap of a closed track."""
        return self.line.closed

    def beta(self, s_m: float) -> tuple[float, float]:
        """(beta*(s), d beta* / ds) on the line, periodic on a closed lap."""
        s_arr, b = self.beta_s_m, self.beta_rad
        L = self.line.length_m
        s = s_m % L if self.closed else min(max(s_m, s_arr[0]), s_arr[-1])
        i = int(np.clip(np.searchsorted(s_arr, s, side="right") - 1, 0, s_arr.size - 2))
        h = s_arr[i + 1] - s_arr[i]
        w = (s - s_arr[i]) / h
        return float(b[i] + w * (b[i + 1] - b[i])), float((b[i + 1] - b[i]) / h)

    def optimum_time_at(self, s_line_m) -> np.ndarray:
        """t*(s): the optimum's time at line position(s) s (unwrapped over laps on a closed track)."""
        s = np.asarray(s_line_m, float)
        if not self.closed:
            return np.interp(s, self.beta_s_m, self.optimum_time_s)
        L = self.line.length_m
        lap = np.floor(s / L)
        return np.interp(s - lap * L, self.beta_s_m, self.optimum_time_s) + lap * self.run_time_s

    def scaled_optimum_s(self) -> float:
        """The optimum's time divided by the speed scale: what an exact follower would take, s."""
        return self.run_time_s / self.speed_scale

    def annotate(self, traj: Trajectory, line_s_m: np.ndarray, lap_time_s: float | None,
                 end_s_m: float | None = None) -> Trajectory:
        """A closed-loop Trajectory of this reference with the comparison to the optimum added.

        The samples ``s_m``/``n_m`` become the road's centre-line coordinates (as in the run, so
        the two compare along s); the offset from the racing line moves to ``path_error_m``,
        the distance along the line to ``line_s_m``, and ``time_gap_s`` = t - t*(s) is the time
        lost (positive) to the optimum at the same point of the line. ``stats.extra['follow']``
        holds the lap time, its gap to the optimum and to the optimum / F, and the peak and RMS
        path errors. ``lap_time_s`` and ``end_s_m``: when and where (line position) the run
        was completed, interpolated between control instants.
        """
        S = dict(traj.samples)
        path_err = np.asarray(S["n_m"], float)
        s_c, n_c = self.road.project(S["x_m"], S["y_m"])
        s_c = np.asarray(s_c, float)
        if self.closed:
            L = self.road.length_m
            s_c = np.unwrap(s_c * (2 * math.pi / L)) * (L / (2 * math.pi))
            s_c = s_c - L * round(s_c[0] / L)
        t = np.asarray(S["t_s"], float)
        gap = t - self.optimum_time_at(line_s_m)
        S.update(s_m=s_c, n_m=np.asarray(n_c, float), path_error_m=path_err, line_s_m=line_s_m, time_gap_s=gap)
        ex = dict(traj.stats.extra)
        done = ex.get("outcome") == "completed"
        T = float(lap_time_s) if lap_time_s is not None else float(t[-1])
        res = np.column_stack([S["residual_fx_n"], S["residual_fy_n"], S["residual_mz_nm"]])
        # the optimum's time over the same distance (an open run ends 0.5 m before the end)
        end = float(line_s_m[-1]) if end_s_m is None else float(end_s_m)
        t_opt = self.run_time_s if self.closed else float(self.optimum_time_at(end))
        info = {
            "run": self.run_label, "speed_scale": self.speed_scale, "closed": self.closed,
            "optimum_time_s": t_opt, "scaled_optimum_time_s": t_opt / self.speed_scale,
            "time_s": T if done else None, "gap_s": T - t_opt if done else None,
            "gap_pct": 100.0 * (T / t_opt - 1.0) if done else None,
            "gap_to_scaled_pct": 100.0 * (T * self.speed_scale / t_opt - 1.0) if done else None,
            "distance_m": float(line_s_m[-1]), "line_length_m": self.line.length_m,
            "max_path_error_m": float(np.max(np.abs(path_err))),
            "rms_path_error_m": float(np.sqrt(np.mean(path_err ** 2))),
            "mean_abs_residual": [float(v) for v in np.mean(np.abs(res), axis=0)],
        }
        ex["follow"] = info
        ex["max_abs_n_m"] = float(np.max(np.abs(n_c)))
        ex["final_s_m"] = float(s_c[-1])
        if done:
            ex["manoeuvre_time_s"] = T
        stats = dataclasses.replace(traj.stats, extra=ex)
        return Trajectory(samples=S, scenario=traj.scenario, stats=stats, label=traj.label)


def _run_state(run: Trajectory, i: int, scale: float) -> dict:
    S = run.samples
    return {"vx": float(S["vx_mps"][i]) * scale, "vy": float(S["vy_mps"][i]) * scale,
            "r": float(S["yaw_rate_radps"][i]) * scale, "omega": np.asarray(S["omega_radps"][i], float) * scale,
            "x": float(S["x_m"][i]), "y": float(S["y_m"][i]), "psi": float(S["psi_rad"][i])}


def build_reference(run: Trajectory, road: Track, speed_scale: float = 1.0, where: str = "run",
                    rear_steer_zero: bool = False, tyre_bc: tuple[float, float] | None = None,
                    rear_slip_rule: str = "tyre") -> RunReference:
    """The reference of a closed loop that drives ``run`` on ``road`` at ``speed_scale`` times its speed.

    Parameters
    ----------
    run : Trajectory
        A successful minimum-time run (``scenario['kind'] == 'mintime'``).
    road : Track
        The track it was solved on (its name must be the run's, and the run's racing line must lie
        where its (s, n) put it on this track within :data:`RUN_ON_TRACK_TOL_M`).
    speed_scale : float
        F in (0, 1.2].
    where : str
        How to name the run in error messages (its file or name).
    rear_steer_zero : bool
        The car that drives it has its rear steers fixed at zero (``4wim-2ws``): the side slip
        is corrected for F != 1 (beta* + alpha_r* - alpha_r(F), see the module docstring).
    tyre_bc : (float, float), optional
        The magic formula's B and C for that correction (the controller's tyre); default the
        run's vehicle's.
    rear_slip_rule : {"tyre", "linear"}
        ``linear``: the former correction beta* + (1 - F^2) alpha_r* (a linear tyre's,
        :data:`.reference.REAR_SLIP_RULES`).

    Raises
    ------
    FollowError
        A run that is not a minimum-time optimum, of another track, or a bad scale.
    """
    F = check_speed_scale(speed_scale)
    check_run(run, where)
    name = run.scenario["track"]
    if Path(str(name)).stem != Path(road.name).stem and str(name) != road.name:
        raise FollowError(f"{where} was solved on {name!r}, not on {road.name!r}")
    S = run.samples
    s_c, n_c = np.asarray(S["s_m"], float), np.asarray(S["n_m"], float)
    x, y = np.asarray(S["x_m"], float), np.asarray(S["y_m"], float)
    try:
        xr, yr = road.to_world(s_c, n_c)
    except TrackError as exc:
        raise FollowError(f"the run does not fit {road.name}: {exc}") from None
    off = float(np.max(np.hypot(xr - x, yr - y)))
    if off > RUN_ON_TRACK_TOL_M:
        raise FollowError(f"the run's racing line lies {off:.1f} m from where its (s, n) put it on {road.name}: "
                          "it was solved on another track")
    closed = bool(road.closed)
    if closed and s_c[-1] >= road.length_m - 1e-6 and math.hypot(x[-1] - x[0], y[-1] - y[0]) < 1e-6:
        keep = slice(0, s_c.size - 1)       # the closing node repeats the first one
    else:
        keep = slice(0, s_c.size)
    if closed and s_c[-1] < road.length_m - 0.5 * (s_c[-1] - s_c[0]) / max(s_c.size - 1, 1) - 1.0:
        raise FollowError(f"the run covers {s_c[-1]:.0f} m of the {road.length_m:.0f} m loop of {road.name}: not a lap")
    p = road.at(s_c)
    wl = np.maximum(p["width_left_m"] - n_c, 0.1)
    wr = np.maximum(p["width_right_m"] + n_c, 0.1)
    try:
        line = Track.from_points(x[keep], y[keep], wl[keep], wr[keep], closed, f"{road.name}-line",
                                 LINE_SMOOTHING_M, ds_m=LINE_DS_M, clip_widths=True, length_tol=0.02,
                                 source=f"racing line of {run.label or 'a minimum-time run'}")
    except TrackError as exc:
        raise FollowError(f"the run's racing line cannot be followed: {exc}") from None
    s_line, _ = line.project(x, y)
    s_line = np.asarray(s_line, float)
    if closed:
        s_line = np.unwrap(s_line * (2 * math.pi / line.length_m)) * (line.length_m / (2 * math.pi))
        s_line = s_line - s_line[0] if abs(s_line[0]) > line.length_m / 2 else s_line
        s_line[0] = 0.0 if abs(s_line[0]) < 1.0 else s_line[0]
    s_line = np.maximum.accumulate(s_line)
    t = np.asarray(S["t_s"], float)
    speed = np.asarray(S["speed_mps"], float) * F
    beta = np.arctan2(np.asarray(S["vy_mps"], float), np.asarray(S["vx_mps"], float))
    if rear_slip_rule not in REAR_SLIP_RULES:
        raise FollowError(f"unknown rear slip rule {rear_slip_rule!r}; choose one of: {', '.join(REAR_SLIP_RULES)}")
    if rear_steer_zero and F != 1.0 and rear_slip_rule == "linear":    # a linear tyre's F^2 alpha_r*
        beta = beta + (1.0 - F * F) * np.mean(np.asarray(S["slip_angle_rad"], float)[:, 2:4], axis=1)
    elif rear_steer_zero and F != 1.0:     # the rear slip angle at F^2 times the force (zero rear steer, mintime eq 6)
        if tyre_bc is None:
            from ..params import load_vehicle
            p = load_vehicle(scenario_defaults(run, where)["vehicle"])
            tyre_bc = (p.tyre_b, p.tyre_c)
        rear = slice(2, 4)
        alpha_s = np.asarray(S["slip_angle_rad"], float)[:, rear]
        alpha_f = rear_slip_angle_at_scale(np.asarray(S["slip"], float)[:, rear], alpha_s, F, *tyre_bc)
        beta = beta + np.mean(alpha_s, axis=1) - np.mean(alpha_f, axis=1)
    start = _run_state(run, 0, F)
    start["vy"] = start["vx"] * math.tan(float(beta[0]))
    good = np.concatenate([[True], np.diff(s_line) > 1e-3])
    s_line, t, speed, beta = s_line[good], t[good], speed[good], beta[good]
    if closed:   # close the periodic tables at the loop length
        L = line.length_m
        if s_line[-1] < L - 1e-6:
            s_line = np.append(s_line, L)
            speed, beta = np.append(speed, speed[0]), np.append(beta, beta[0])
            t = np.append(t, float(S["t_s"][-1]))
    if np.any(speed <= 0):
        raise FollowError("the run stands still somewhere: its speed profile cannot be followed")
    return RunReference(
        line=line, speed=SpeedProfile(s_line, speed, label=f"{F:g} x the speed of {run.label or 'the run'}"),
        beta_s_m=s_line, beta_rad=beta, optimum_time_s=t, speed_scale=F, initial_state=start,
        road=road, run_label=run.label, run_time_s=float(S["t_s"][-1] - S["t_s"][0]),
    )


def rear_slip_angle_at_scale(kappa, alpha_rad, speed_scale: float, b: float, c: float) -> np.ndarray:
    """Slip angles at which tyres at slip (kappa, alpha) give ``speed_scale``^2 times their force.

    A car that drives a run at F times its speed needs F^2 times its accelerations, so about F^2
    times its tyre forces. The magic formula (mintime eqs 7-9) gives a force along the theoretical
    slip vector sigma = (kappa, tan alpha) / (1 + kappa) of magnitude mu F_z sin(C atan(B |sigma|)):
    the slip vector scaled along its own direction to |sigma'| with sin(C atan(B |sigma'|)) =
    F^2 sin(C atan(B |sigma|)), on the rising branch (B |sigma'| <= tan(pi / (2 C)); a force above
    the peak is the peak), gives that force in the same direction. Returns tan alpha' =
    sigma'_C / (1 - sigma'_L) as an angle. In the tyre's linear range alpha' = F^2 alpha.

    Parameters
    ----------
    kappa, alpha_rad : array_like
        Slip ratios and slip angles (rad) of the tyres at scale 1 (same shape).
    speed_scale : float
        F > 0.
    b, c : float
        The magic formula's B and C (mintime eq 9).

    Returns
    -------
    numpy.ndarray
        The slip angles alpha' (rad), the shape of ``alpha_rad``, with alpha's sign.
    """
    kappa, alpha = np.broadcast_arrays(np.asarray(kappa, float), np.asarray(alpha_rad, float))
    s_l, s_c = kappa / (1.0 + kappa), np.tan(alpha) / (1.0 + kappa)       # eq 7
    sig = np.hypot(s_l, s_c)
    y = np.sin(c * np.arctan(b * sig)) * speed_scale ** 2                 # |F'| / (mu F_z), eqs 8-9
    sig_new = np.tan(np.arcsin(np.minimum(y, 1.0)) / c) / b               # rising branch
    ratio = np.divide(sig_new, sig, out=np.zeros_like(sig), where=sig > 0)
    return np.arctan2(s_c * ratio, 1.0 - s_l * ratio)


class RoadCheck:
    """The CoG's position relative to the road edges, for a car that follows a line off the centre line.

    :meth:`outside_m` projects on the road's centre line near the previous projection
    (:class:`~.reference.TrackTable`) and returns how far the CoG is beyond the nearer edge
    (negative: inside).
    """

    def __init__(self, road: Track):
        self.road = road
        self.table = TrackTable(road)
        p = road.at(self.table.s)
        self._wl, self._wr = p["width_left_m"].tolist(), p["width_right_m"].tolist()
        self._s: float | None = None

    def outside_m(self, x_m: float, y_m: float) -> tuple[float, float, float]:
        """(s, n, distance beyond the road edge) of the CoG, m."""
        s, n = self.table.project(x_m, y_m, self._s)
        self._s = s
        wl, wr = self.table.lerp(self._wl, s), self.table.lerp(self._wr, s)
        return s, n, max(n - wl, -n - wr)


__all__ = [
    "EXAMPLES_DIR", "FollowError", "LINE_SMOOTHING_M", "OK_RUN_STATUSES", "RoadCheck", "RunReference",
    "SPEED_SCALE_MAX", "build_reference", "rear_slip_angle_at_scale", "check_run", "check_speed_scale", "load_run", "scenario_defaults",
]
