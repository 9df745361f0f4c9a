"""The minimum-time problem as an object: build once, solve with starts, continuation and hooks.

:class:`MinTimeProblem` turns a :class:`~core.mintime.scenario.Scenario` into the NLP of
:mod:`core.mintime.ocp` and solves it with IPOPT (MUMPS):

1. **initial guess** (``guess_mu_scales``): the quasi-steady point-mass speed profile on the
   centre line at mu, then at 0.85 mu, ... (docs/pitfalls.md "Several starts"), or a warm start from an
   earlier :class:`~core.trajectory.Trajectory` (interpolated in s);
2. **causal allocation** (``causal_starts``): several starts (the optimal-allocation
   solution, the point-mass guess, and optionally a continuation in the regularisation eps
   of gamma0's pole through ``SolveOptions.gamma0_continuation`` to ``gamma0_eps``,
   1.0 -> 0.5 -> 0.25 by default, warm-started with multipliers); a start that fails at
   the final eps is retried by continuation; the fastest solved end point is kept (the causal
   NLP has many local optima);
3. **solve**: every IPOPT iteration calls the progress hook (iteration, objective,
   infeasibility), checks the cancel event and the wall-time limit; IPOPT's return status is
   mapped to ``solved``, ``acceptable``, ``infeasible``, ``failed``, ``cancelled`` or
   ``timeout``, never raised;
4. **bounds** (an energy budget or a time bound): a closed lap whose budget its point-mass guess
   exceeds starts from that guess capped in speed (:meth:`MinTimeProblem.budget_guess`); a first
   start that has not converged after :attr:`MinTimeProblem.BOUND_CHECK_ITER` iterations is
   stopped and the least energy (or the minimum time) solved: a bound below it raises
   :class:`~core.energy.EnergyError` with that figure, otherwise its run is the next start.
   A causal run's energy budget is checked against the optimal allocation's least energy (no
   causal run needs less), so once its optimal reference has met the budget the causal starts
   run uncapped (a causal start stopped at the cap first has the reference solved, then goes on).

The NLP of a structure (grid, vehicle, powertrain, allocation, limits, scheme, options) is
cached in the process, so repeated solves (warm starts, other mu or v0) skip the build.
"""
from __future__ import annotations

import json
import math
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from core import compiled
from core.compiled import CompileSettingError
from core.energy import J_PER_KWH, BoundError, EnergyError
from core.powertrain import limit_set
from core.trajectory import SolverStats, Trajectory

from .grid import Grid, make_grid
from .guess import energy_guess, guess_from_speed, guess_from_trajectory, point_mass_speed
from .ocp import ENERGY_OBJECTIVE_SCALE_J, NLP_PARAMETERS, Structure, Transcription
from .scenario import MinTimeError, Scenario

STATUSES = ("solved", "acceptable", "infeasible", "failed", "cancelled", "timeout")
"""Outcomes of a solve, best first (``SolverStats.status``)."""
OK_STATUSES = ("solved", "acceptable")

_IPOPT_STATUS = {
    "Solve_Succeeded": "solved",
    "Solved_To_Acceptable_Level": "acceptable",
    "Feasible_Point_Found": "acceptable",
    "Infeasible_Problem_Detected": "infeasible",
    "Maximum_WallTime_Exceeded": "timeout",
    "Maximum_CpuTime_Exceeded": "timeout",
}


ENERGY_OBJECTIVE_KWH = ENERGY_OBJECTIVE_SCALE_J / J_PER_KWH
"""kWh per unit of IPOPT's objective of minimum energy (the battery energy in units of
``ENERGY_OBJECTIVE_SCALE_J``): for its progress reports and its multipliers."""


@dataclass(frozen=True)
class SolveProgress:
    """One progress report, sent at every IPOPT iteration."""

    stage: str
    """What is being solved, e.g. ``"start 1/2 (point mass 1.00 mu)"`` or ``"causal eps 0.2"``."""
    iteration: int
    """IPOPT iteration within the stage."""
    objective: float
    """Current objective in :attr:`objective_unit`: the manoeuvre time plus the small smoothing
    penalty (s), or for minimum energy (``Scenario.time_s``) the battery energy plus that penalty (kWh)."""
    infeasibility: float
    """Largest violation of the (scaled) constraints."""
    fraction: float
    """A rough estimate of the overall progress in [0, 1]."""
    elapsed_s: float
    """Wall time since ``solve`` began."""
    stage_number: int = 1
    """Which stage this is (1, 2, ...): every IPOPT run (start, continuation step) is one."""
    n_stages: int = 1
    """How many stages the solve plans (a progress display shows "stage n of m")."""
    objective_unit: str = "s"
    """``"s"`` (minimum time) or ``"kWh"`` (minimum energy: a time-bounded run or the least-energy
    check of a budget)."""


    @property
    def message(self) -> str:
        """One line for a progress bar: stage, iteration, objective and infeasibility."""
        obj = f"{self.objective:.4f} kWh" if self.objective_unit == "kWh" else f"{self.objective:.3f} s"
        return f"{self.stage}: it {self.iteration}, {obj}, inf {self.infeasibility:.1e}"


ProgressFn = Callable[..., None]
"""``progress(info: SolveProgress)``, or ``progress(fraction, message)`` (the signature of
``app.cliutil.Progress``): a callable that takes two positional arguments gets the second form."""


def _progress_adapter(fn):
    """Call ``fn`` with a SolveProgress, or with (fraction, message) if it takes two arguments."""
    if fn is None:
        return None
    import inspect

    try:
        params = inspect.signature(fn).parameters.values()
        # the positional parameters a call must fill (a default, e.g. ``job=job`` bound in a loop, is not one)
        required = [q for q in params if q.kind in (q.POSITIONAL_ONLY, q.POSITIONAL_OR_KEYWORD) and q.default is q.empty]
        two = len(required) >= 2
    except (TypeError, ValueError):
        two = False
    if two:
        return lambda info: fn(info.fraction, info.message)
    return fn


@dataclass
class _Attempt:
    label: str
    status: str
    message: str
    z: np.ndarray
    lam_x: np.ndarray | None
    lam_g: np.ndarray | None
    iterations: int
    wall_s: float
    time_s: float
    eps: float
    timing: dict = field(default_factory=dict)
    lam_p: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.status in OK_STATUSES

    def summary(self) -> dict:
        return {"label": self.label, "status": self.status, "message": self.message, "iterations": self.iterations,
                "wall_s": round(self.wall_s, 4), "time_s": self.time_s, "eps": self.eps}


@dataclass
class _Context:
    progress: ProgressFn | None
    cancel: threading.Event | None
    deadline: float
    t0: float
    n_stages: int
    stage_index: int = 0
    cancelled: bool = False
    timed_out: bool = False
    bound_checked: set[int] = field(default_factory=set)
    """``id`` of each problem whose energy budget or time bound has been checked in this solve
    (:meth:`MinTimeProblem._check_bound`: once per problem, the causal one's optimal reference is another)."""
    extra_iterations: int = 0
    """IPOPT iterations of the bound checks' sub-solves (counted in the result's iterations)."""
    bound_check: dict | None = None
    """What the last bound check found (``stats.extra["bound_check"]``)."""

    def stopped(self) -> bool:
        return self.cancelled or self.timed_out

    def check(self) -> bool:
        if self.cancel is not None and self.cancel.is_set():
            self.cancelled = True
        if time.monotonic() > self.deadline:
            self.timed_out = True
        return self.stopped()


_CACHE: OrderedDict[str, Transcription] = OrderedDict()
_DUALS: weakref.WeakKeyDictionary[Trajectory, tuple] = weakref.WeakKeyDictionary()
"""IPOPT's solution and multipliers of each result of this process, for exact warm starts."""
_CACHE_LOCK = threading.Lock()
_CACHE_SIZE = 8
_SOLVING: set[int] = set()
"""Idents of the threads inside an NLP solver call (:func:`solver_running`)."""


def solver_running(thread_ident: int | None = None) -> bool:
    """Whether a thread (default: the calling one) is inside an NLP solver call (IPOPT, FATROP) of
    this module. A signal handler that wants a solve to stop waits for the solver's next iteration
    callback then (CasADi turns an exception raised in its callback into a stopped solve that
    carries on), and may interrupt at once otherwise (building the NLP, computing the outputs)."""
    return (threading.get_ident() if thread_ident is None else thread_ident) in _SOLVING



def _transcription(st: Structure, key: str) -> Transcription:
    with _CACHE_LOCK:
        tr = _CACHE.get(key)
        if tr is not None:
            _CACHE.move_to_end(key)
            return tr
    tr = Transcription(st)
    with _CACHE_LOCK:
        _CACHE[key] = tr
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return tr


def clear_transcription_cache() -> None:
    """Forget the NLPs built in this process, so that the next solve builds its own (a cold start,
    as benchmarks measure it)."""
    with _CACHE_LOCK:
        _CACHE.clear()


class MinTimeProblem:
    """The minimum-time problem of one scenario (mintime eq 20).

    Parameters
    ----------
    scenario : Scenario
        What to solve. Bad input (unknown names, a step longer than the track, a track shorter
        than two steps, an open track asked to be a lap) raises a ``ValueError`` subclass
        (:class:`~core.mintime.scenario.MinTimeError`, ``TrackError``, ``ParameterError``) here.

    Examples
    --------
    >>> prob = MinTimeProblem(Scenario(track="hairpin", v0_kmh=100))
    >>> traj = prob.solve()
    >>> traj.stats.status, traj.duration_s
    """

    def __init__(self, scenario: Scenario):
        if not isinstance(scenario, Scenario):
            raise MinTimeError(f"expected a Scenario, got {type(scenario).__name__}")
        # a bad $TORQUELAB_COMPILE is refused here, with the other bad input: read only when the
        # first NLP was built, it made each start 'failed' and the run a failed solve
        compiled.mode()
        self.scenario = scenario
        self.bound_known_feasible = False
        """Skip the bound check (:meth:`_check_bound`): the bound is known to be met by some run
        (:meth:`minimum_energy_problem`'s generous time)."""
        self.reference_of_causal = False
        """This optimal-allocation problem is the reference of a causal one (:meth:`_optimal_reference`):
        a bound it refuses is refused for the causal scenario, and the message says so."""
        self.params = scenario.vehicle_params()
        self.powertrain = scenario.powertrain_obj()
        self.wheel_limits = limit_set(scenario.limits, self.params)
        self.grid: Grid = make_grid(scenario)
        if scenario.energy_active and self.params.energy is None:
            raise EnergyError(f"vehicle {self.params.name!r} has no [energy] section: an energy budget, a time bound "
                              "or --energy needs one (see docs/energy.md)")
        self.structure = Structure(
            grid=self.grid, params=self.params, powertrain=self.powertrain,
            limits=self.powertrain.motor_limits(self.wheel_limits), allocation=scenario.allocation,
            scheme=scenario.scheme, options=scenario.options, end=scenario.end,
            energy=self.params.energy if scenario.energy_active else None, objective=scenario.objective,
            wheel_drive_scale=scenario.wheel_drive_scale,
        )
        d = scenario.to_dict()
        for k in ("v0_kmh", "mu"):
            d.pop(k)
        if "energy" in d:  # the budget and the time bound are bounds, not structure
            d["energy"] = {"objective": d["energy"]["objective"]}
        d["options"] = {k: v for k, v in d["options"].items()
                        if k not in ("causal_starts", "guess_mu_scales", "keep_best", "max_iter", "gamma0_eps", "gamma0_continuation")}
        d["vehicle"] = replace(self.params, mu_max=1.0).to_dict()
        self._key = json.dumps(d, sort_keys=True, default=str)
        self._tr: Transcription | None = None

    # -- pieces --------------------------------------------------------------------------
    @property
    def transcription(self) -> Transcription:
        """The NLP (built on first use, shared between problems of the same structure)."""
        if self._tr is None:
            self._tr = _transcription(self.structure, self._key)
        return self._tr

    @property
    def v0_mps(self) -> float | None:
        sc = self.scenario
        if self.grid.closed or sc.v0_kmh is None:
            return None
        return sc.v0_kmh / 3.6

    def point_mass_guess(self, mu_scale: float = 1.0) -> dict[str, np.ndarray]:
        """Node values from the quasi-steady point-mass profile at ``mu_scale`` mu."""
        v = point_mass_speed(self.grid, self.params, self.wheel_limits, mu_scale, self.v0_mps)
        return self._with_energy(guess_from_speed(self.grid, self.params, v))

    BUDGET_GUESS_LABEL = "speed guess within the budget"
    """Label of the start :meth:`budget_guess` gives."""

    def budget_guess(self) -> dict[str, np.ndarray] | None:
        """A closed lap with an energy budget its point-mass guess exceeds: that guess capped at the
        speed (found by bisection) at which the guess's own estimate of the lap energy
        (:func:`~core.mintime.guess.energy_guess`) meets the budget; ``None`` otherwise.

        A far budget otherwise starts from a lap much faster than it allows: on the Norisring at
        10 m, 0.3 kWh took 469 iterations from the point-mass guess and 186 from this one, 1.0 kWh
        125 and 110 (docs/pitfalls.md "Energy"). Open manoeuvres keep the point-mass start: they
        can spend their entry speed instead (the hairpin took more iterations from a capped guess).
        """
        if "_budget_guess" not in self.__dict__:  # computed once per problem (n_stages and the start)
            self._budget_guess = self._capped_guess()
        return self._budget_guess

    def _capped_guess(self) -> dict[str, np.ndarray] | None:
        sc = self.scenario
        if sc.energy_kwh is None or not self.grid.closed or self.structure.energy is None:
            return None
        budget_j = sc.energy_kwh * J_PER_KWH
        v = point_mass_speed(self.grid, self.params, self.wheel_limits, 1.0, self.v0_mps)

        def capped(v_cap: float) -> tuple[dict[str, np.ndarray], float]:
            g = self._with_energy(guess_from_speed(self.grid, self.params, np.minimum(v, v_cap)))
            return g, float(g["e_lap"][0, 0])

        if capped(float(np.max(v)))[1] <= budget_j:
            return None
        lo, hi = 1.0, float(np.max(v))  # m/s: the estimate falls with the cap
        for _ in range(25):
            mid = 0.5 * (lo + hi)
            if capped(mid)[1] > budget_j:
                hi = mid
            else:
                lo = mid
        return capped(lo)[0]

    def _with_energy(self, guess: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Energy model: add the brake torques and the battery state to a guess (``guess.energy_guess``)."""
        if self.structure.energy is not None:
            guess.update(energy_guess(self.grid, self.params, self.structure.energy, guess,
                                      self.structure.wheel_drive_scale))
        return guess

    def _pack(self, guess: dict[str, np.ndarray]) -> np.ndarray:
        z = self.transcription.pack(guess)
        lbx, ubx = self._bounds()
        return np.clip(z, lbx, ubx)

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        tr = self.transcription
        lbx, ubx = tr.lbx.copy(), tr.ubx.copy()
        v0 = self.v0_mps
        if v0 is not None:
            blk = tr.vars.block("w")
            i = tr.vx_index()
            lbx[blk.indices()[i, 0]] = ubx[blk.indices()[i, 0]] = v0 / blk.scale[i, 0]
        budget = self.scenario.energy_kwh
        tr.energy_bounds(lbx, ubx, None if budget is None else budget * J_PER_KWH)
        return lbx, ubx

    def _gbounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Constraint bounds of this scenario (the transcription's, plus a time bound of the energy objective)."""
        tr = self.transcription
        if tr.time_row is None:
            return tr.lbg, tr.ubg
        lbg, ubg = tr.lbg.copy(), tr.ubg.copy()
        tr.time_bounds(lbg, ubg, self.scenario.time_s)
        return lbg, ubg

    # -- one IPOPT run ---------------------------------------------------------------------
    def _run(self, label: str, z0: np.ndarray, eps: float, ctx: _Context, lam: tuple | None = None,
             weight: float | None = None, iter_cap: int | None = None) -> _Attempt:
        """One IPOPT run from ``z0`` (multipliers ``lam`` for a warm start); ``iter_cap`` stops it
        after that many iterations as ``failed`` (the bound check of :meth:`_solve_optimal` and
        :meth:`_solve_causal`)."""
        tr = self.transcription
        w = self.scenario.options.smoothing_weight if weight is None else weight
        pval = tr.parameters(self.params, eps, w)
        stage = ctx.stage_index
        ctx.stage_index += 1
        if ctx.check():
            return self._stopped_attempt(label, z0, eps, ctx, 0, 0.0)
        warm = lam is not None
        try:
            solver = tr.solver(warm, self.scenario.options.max_iter, self.scenario.options.print_level)
        except CompileSettingError:  # the setting changed since __init__: bad input, not a failed start
            raise
        except Exception as exc:  # casadi raises RuntimeError with its own text
            return _Attempt(label, "failed", f"building the NLP failed: {exc}", z0, None, None, 0, 0.0, math.nan, eps)
        cb = tr.callback
        lbg, ubg = self._gbounds()
        cb.lbg, cb.ubg = lbg, ubg
        cb.iteration = 0

        capped = []
        to_kwh = ENERGY_OBJECTIVE_KWH if self.scenario.objective == "energy" else None

        def hook(it: int, obj: float, inf: float) -> bool:
            if iter_cap is not None and it >= iter_cap:
                capped.append(it)
                return True
            if ctx.progress is not None:
                frac = (stage + min(it / 80.0, 0.95)) / max(ctx.n_stages, 1)
                try:
                    ctx.progress(SolveProgress(label, it, obj if to_kwh is None else obj * to_kwh, inf, min(frac, 1.0),
                                               time.monotonic() - ctx.t0, stage + 1, max(ctx.n_stages, stage + 1),
                                               "s" if to_kwh is None else "kWh"))
                except Exception:  # a broken progress display must not kill the solve
                    ctx.progress = None
            return ctx.check()

        cb.hook = hook
        lbx, ubx = self._bounds()
        args = dict(x0=z0, p=pval, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        if warm:
            args.update(lam_x0=lam[0], lam_g0=lam[1])
        t0 = time.monotonic()
        me = threading.get_ident()
        _SOLVING.add(me)
        try:
            sol = solver(**args)
            st = solver.stats()
        except Exception as exc:
            cb.hook = None
            return _Attempt(label, "failed", f"IPOPT raised: {' '.join(str(exc).split())[:300]}", z0, None, None,
                            cb.iteration, time.monotonic() - t0, math.nan, eps)
        finally:
            _SOLVING.discard(me)
            cb.hook = None
        ret = st.get("return_status", "unknown")
        if ret == "User_Requested_Stop" and capped and not ctx.stopped():
            status, ret = "failed", f"not converged in {iter_cap} iterations (the bound is checked)"
        elif ret == "User_Requested_Stop" or ctx.stopped():
            status = "cancelled" if ctx.cancelled else "timeout" if ctx.timed_out else "failed"
        else:
            status = _IPOPT_STATUS.get(ret, "failed")
        z = np.asarray(sol["x"]).ravel()
        t_man, _ = tr.time_and_penalty(z, pval)
        timing = {k: float(v) for k, v in st.items() if k.startswith("t_wall_") or k.startswith("n_call_")}
        return _Attempt(label, status, ret, z, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel(),
                        int(st.get("iter_count", cb.iteration)), time.monotonic() - t0, float(t_man), eps, timing,
                        np.asarray(sol["lam_p"]).ravel())

    def _stopped_attempt(self, label, z0, eps, ctx, its, wall):
        status = "cancelled" if ctx.cancelled else "timeout"
        return _Attempt(label, status, f"{status} before the solver started", z0, None, None, its, wall, math.nan, eps)

    def _zero_lam(self) -> tuple[np.ndarray, np.ndarray]:
        """Zero multipliers: a primal warm start through the warm-start solver (small barrier)."""
        tr = self.transcription
        return np.zeros(tr.n_variables), np.zeros(tr.n_constraints)

    def _continuation(self, label: str, z0: np.ndarray, ctx: _Context, eps_seq, attempts: list,
                      lam0: tuple | None = None, iter_cap: int | None = None) -> _Attempt:
        """Causal: solve along the eps sequence, each stage warm-started from the previous one
        (the first from ``lam0`` if given, else cold); ``iter_cap`` as in :meth:`_run`."""
        z, lam, last = z0, lam0, None
        for eps in eps_seq:
            a = self._run(f"{label}, eps {eps:g}", z, eps, ctx, lam, iter_cap=iter_cap)
            attempts.append(a)
            last = a
            if ctx.stopped():
                break
            if a.ok or a.status == "failed":
                z = a.z  # even a failed stage usually moved towards the next one
                lam = (a.lam_x, a.lam_g) if a.ok else None
        return last

    # -- the solve ---------------------------------------------------------------------------
    def solve(self, progress: ProgressFn | None = None, cancel: threading.Event | None = None,
              warm_start: Trajectory | None = None, max_wall_s: float | None = None) -> Trajectory:
        """Solve and return the :class:`~core.trajectory.Trajectory` (a failed solve is a status, not an exception).

        Parameters
        ----------
        progress : callable, optional
            Called at every IPOPT iteration with a :class:`SolveProgress`, or with
            ``(fraction, message)`` if it takes two positional arguments (a progress bar).
        cancel : threading.Event, optional
            Set it (from another thread) to stop; the result then has status ``cancelled``.
        warm_start : Trajectory, optional
            An earlier solution (any step, scheme or allocation on the same track) to start from.
        max_wall_s : float, optional
            Wall-time limit for the whole solve (status ``timeout`` when reached).

        Returns
        -------
        Trajectory
            ``stats.status`` is one of :data:`STATUSES`; for anything but ``solved`` and
            ``acceptable`` the samples are the solver's last iterate (or the initial guess).

        Raises
        ------
        EnergyError
            An energy budget below the least energy found, or a time bound below the minimum
            time found (one line with that figure; :meth:`_check_bound`).
        """
        t0 = time.monotonic()
        sc, opt = self.scenario, self.scenario.options
        deadline = t0 + (max_wall_s if max_wall_s is not None else math.inf)
        causal_mode = sc.allocation == "causal"
        if causal_mode:
            n_stages = len(opt.causal_starts) + (1 if "from-optimal" in opt.causal_starts else 0) \
                + (len(opt.gamma0_continuation) if "continuation" in opt.causal_starts else 0) + (warm_start is not None)
        else:
            n_stages = 1 if warm_start is not None else len(opt.guess_mu_scales) + (self.budget_guess() is not None)
        ctx = _Context(_progress_adapter(progress), cancel, deadline, t0, n_stages)
        attempts: list[_Attempt] = []
        if self.bounded and (self.bound_known_feasible or self._meets_bound(warm_start)):
            ctx.bound_checked.add(id(self))  # nothing to check: a run meets the bound
        tb = time.monotonic()
        try:
            tr = self.transcription
        except Exception as exc:
            raise MinTimeError(f"could not build the minimum-time NLP: {exc}") from None
        construct_s = time.monotonic() - tb
        build0 = tr.build_s
        if causal_mode:
            finals = self._solve_causal(ctx, warm_start, attempts)
        else:
            finals = self._solve_optimal(ctx, warm_start, attempts)
        ok = [a for a in finals if a is not None and a.ok]
        if ok:
            best = min(ok, key=lambda a: a.time_s)
        else:
            # (a causal solve stopped in its optimal reference stage has only that sub-problem's
            # attempts, whose variables are not this NLP's: they cannot be a result here)
            cands = [a for a in finals if a is not None] or \
                [a for a in attempts if np.size(a.z) == tr.n_variables]
            best = cands[-1] if cands else None
        if best is None:  # stopped before anything of this NLP ran
            z0 = self._pack(self.point_mass_guess())
            best = self._stopped_attempt("initial guess", z0, opt.gamma0_eps, ctx, 0, 0.0)
            if attempts:  # only the causal one's optimal reference ran: say so (it did iterate)
                its = sum(a.iterations for a in attempts)
                best = replace(best, label=attempts[-1].label,
                               message=f"{best.status} before any causal start, after {its} iteration{'' if its == 1 else 's'} "
                                       "of the optimal reference; the samples are the initial guess")
        if ctx.cancelled:
            best = replace(best, status="cancelled")
        elif ctx.timed_out and not best.ok:  # the limit's words, not the last attempt's (say, a capped first start)
            best = replace(best, status="timeout", message=f"wall-time limit of {max_wall_s:g} s reached "
                                                           f"(last attempt: {best.label}, {best.message})")
        wall = time.monotonic() - t0
        build_s = construct_s + tr.build_s - build0  # this solve's share: transcription and solver builds
        extra = {
            "attempts": [a.summary() for a in attempts], "chosen": best.label, "n_steps": self.grid.n_steps,
            "ds_m": self.grid.ds_m, "closed": self.grid.closed, "timed_from_node": self.grid.timed_from,
            "build_s": round(build_s, 4), "timing": _sum_timing(attempts), "gamma0_eps": best.eps,
        }
        extra["objective"] = sc.objective
        if best.ok and best.lam_p is not None:
            # IPOPT's lam_p is MINUS d(optimal objective)/dp (docs/pitfalls.md "Sensitivities"); the
            # objective is the NLP's (manoeuvre time, any run-in, plus the smoothing penalty), or for
            # minimum energy the battery energy in units of ENERGY_OBJECTIVE_SCALE_J, given here in kWh
            # (extra["objective"] says which: "time", s per SI unit, or "energy", kWh per SI unit)
            unit = ENERGY_OBJECTIVE_KWH if sc.objective == "energy" else 1.0
            extra["d_objective_d_param"] = {name: float(-best.lam_p[i]) * unit for i, name in enumerate(NLP_PARAMETERS)
                                            if name not in ("gamma0_eps", "smoothing_weight")}
        if self.bounded and not best.ok and not ctx.stopped() and id(self) not in ctx.bound_checked:
            self._check_bound(ctx)  # raises for a bound no run can meet
        if ctx.bound_check is not None:
            extra["bound_check"] = ctx.bound_check
        stats = SolverStats(
            status=best.status, message=best.message,
            iterations=sum(a.iterations for a in attempts) + ctx.extra_iterations,
            wall_s=wall, n_variables=tr.n_variables, n_constraints=tr.n_constraints, objective=best.time_s,
            extra=extra,
        )
        from .output import trajectory_from_solution

        traj = trajectory_from_solution(self, best.z, best.eps, stats)
        if best.ok and best.lam_x is not None:
            _DUALS[traj] = (self._key, best.z, best.lam_x, best.lam_g)
        return traj

    # -- energy: a budget no run can meet --------------------------------------------------
    GENEROUS_TIME_FACTOR = 3.0
    """The least energy of a manoeuvre is searched among runs at most this many times slower
    than the point-mass minimum time (docs/pitfalls.md "Energy": minimum energy subject to a generous time)."""

    def minimum_energy_problem(self) -> MinTimeProblem:
        """The minimum-energy problem of this scenario, with a generous time bound."""
        t_pm = float(np.sum(self.point_mass_guess()["dt"][self.grid.timed_from:]))
        sub = MinTimeProblem(self.scenario.replace(energy_kwh=None, time_s=self.GENEROUS_TIME_FACTOR * t_pm))
        sub.bound_known_feasible = True
        return sub

    BOUND_CHECK_ITER = 250
    """A start of a run with an energy budget or a time bound that has not converged after this
    many IPOPT iterations is stopped and the bound checked (:meth:`_check_bound`). A bound no run
    can meet otherwise makes IPOPT iterate to ``max_iter`` once per start: minutes on a lap
    (docs/pitfalls.md "Energy"); feasible bounds converge in well under 250 (57-63 cold on the
    Norisring at 3 m)."""

    @property
    def bounded(self) -> bool:
        """Whether the scenario has an energy budget or a time bound (a bound a run may not meet)."""
        return self.scenario.energy_kwh is not None or self.scenario.time_s is not None

    def _meets_bound(self, traj: Trajectory | None) -> bool:
        """Whether ``traj`` (a warm start) is a solved run that meets this scenario's bound."""
        if traj is None or traj.stats.status not in OK_STATUSES:
            return False
        sc = self.scenario
        if sc.energy_kwh is not None:
            e = float(traj.stats.extra.get("energy_kwh", math.nan))
            return math.isfinite(e) and e <= sc.energy_kwh
        return sc.time_s is not None and float(traj.duration_s) <= sc.time_s

    def _check_bound(self, ctx: _Context) -> Trajectory | None:
        """After a failed start of a bounded run: solve the least energy (for a budget, within
        :attr:`GENEROUS_TIME_FACTOR` times the point-mass time) or the minimum time (for a time
        bound) of the same scenario.

        Returns
        -------
        Trajectory or None
            That run when it solved: it meets the bound, so it is a start for the bounded run;
            ``None`` if it did not solve (nothing can be said of the bound).

        Raises
        ------
        EnergyError
            The bound is below the least energy or the minimum time found (one line, with the figure).
        """
        ctx.bound_checked.add(id(self))
        sc = self.scenario
        budget = sc.energy_kwh is not None
        # a causal budget is checked against the optimal allocation's least energy: the causal rule only
        # constrains that problem further, so no causal run needs less, and the causal least-energy lap
        # is a causal solve itself (the Norisring at 3 m: still in it after 6 minutes; docs/pitfalls.md "Energy")
        via_optimal = budget and sc.allocation == "causal"
        for_causal = via_optimal or self.reference_of_causal
        if budget:
            base = MinTimeProblem(sc.replace(allocation="optimal")) if via_optimal else self
            sub = base.minimum_energy_problem()
        else:
            sub = MinTimeProblem(sc.replace(time_s=None, energy=True))
        what = "least energy" if budget else "minimum time"
        stage = ctx.stage_index
        ctx.n_stages = max(ctx.n_stages, stage + 2)  # the check and a start from its run

        def report(p: SolveProgress) -> None:
            if ctx.progress is not None:
                frac = (stage + min(p.iteration / 80.0, 0.95)) / max(ctx.n_stages, 1)
                ctx.progress(replace(p, stage=f"checking the {'energy budget' if budget else 'time bound'}: {what}",
                                     fraction=min(frac, 1.0), elapsed_s=time.monotonic() - ctx.t0,
                                     stage_number=stage + 1, n_stages=ctx.n_stages))

        left = None if not math.isfinite(ctx.deadline) else max(ctx.deadline - time.monotonic(), 1.0)
        run = sub.solve(progress=report, cancel=ctx.cancel, max_wall_s=left)
        ctx.stage_index += 1
        ctx.check()
        ctx.extra_iterations += run.stats.iterations
        ok = run.stats.status in OK_STATUSES
        figure = float(run.stats.extra.get("energy_kwh", math.nan)) if budget else float(run.duration_s)
        ctx.bound_check = {"kind": what, "status": run.stats.status, "iterations": run.stats.iterations,
                           "wall_s": round(run.stats.wall_s, 4), ("energy_kwh" if budget else "time_s"): figure}
        if not ok or not math.isfinite(figure):
            return None
        # (the causal scenario's name when the figure is the optimal allocation's: the user asked for that one)
        name = (sc.replace(allocation="causal") if for_causal else sc).label().split(",")[0]
        if budget and sc.energy_kwh < figure:
            raise BoundError(
                f"energy budget {sc.energy_kwh:g} kWh is below the least energy found for {name}: {figure:.4f} kWh "
                f"(minimum energy{' with optimal allocation, which no causal run undercuts,' if for_causal else ''} "
                f"within {sub.scenario.time_s:.1f} s, {self.GENEROUS_TIME_FACTOR:g}x the point-mass time)")
        if not budget and sc.time_s < figure:
            raise BoundError(f"time bound {sc.time_s:g} s is below the minimum time found for {name}: {figure:.3f} s"
                             + (" (with optimal allocation, which no causal run beats)" if for_causal else ""))
        return run

    def _warm_point(self, traj: Trajectory) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """Start point and multipliers for a warm start from ``traj``: exact (with IPOPT's
        multipliers) when ``traj`` came from this process and an NLP of the same structure,
        otherwise interpolated in s with zero multipliers."""
        hit = _DUALS.get(traj)
        if hit is not None and hit[0] == self._key:
            return hit[1].copy(), (hit[2].copy(), hit[3].copy())
        return self._pack(self._guess_from(traj)), self._zero_lam()

    def _solve_optimal(self, ctx: _Context, warm_start, attempts) -> list[_Attempt]:
        opt = self.scenario.options
        starts: list[tuple[str, Callable[[], tuple]]] = []
        if warm_start is not None:
            starts.append(("warm start", lambda: self._warm_point(warm_start)))
        elif (capped := self.budget_guess()) is not None:
            starts.append((self.BUDGET_GUESS_LABEL, lambda: (self._pack(capped), None)))
        for _i, s in enumerate(opt.guess_mu_scales):
            starts.append((f"point mass {s:.2f} mu", lambda s=s: (self._pack(self.point_mass_guess(s)), None)))
        finals: list[_Attempt] = []
        i = 0
        while i < len(starts):
            label, make = starts[i]
            i += 1
            z0, lam = make()
            checking = self.bounded and id(self) not in ctx.bound_checked
            a = self._run(label, z0, opt.gamma0_eps, ctx, lam, iter_cap=self.BOUND_CHECK_ITER if checking else None)
            attempts.append(a)
            finals.append(a)
            if ctx.stopped() or (a.ok and not opt.keep_best):
                break
            if checking and not a.ok:
                # a bound no run can meet is refused here (EnergyError); else the run that meets it is the next start
                run = self._check_bound(ctx)
                if ctx.stopped():
                    break
                if run is not None:
                    starts.insert(i, (f"from the {ctx.bound_check['kind']} run", lambda r=run: self._warm_point(r)))
        return finals

    def _solve_causal(self, ctx: _Context, warm_start, attempts) -> list[_Attempt]:
        """Every start of ``causal_starts`` (and the warm start), each at the final eps or by
        continuation; all end points are returned and the caller keeps the fastest solved one."""
        opt = self.scenario.options
        final = (opt.gamma0_eps,)
        chain = tuple(opt.gamma0_continuation) + final

        def cap() -> int | None:  # the bound check's cap until this problem's bound is checked
            return self.BOUND_CHECK_ITER if self.bounded and id(self) not in ctx.bound_checked else None

        refs: list[Trajectory | None] = []

        def reference() -> Trajectory | None:  # the optimal reference, solved once
            if not refs:
                refs.append(self._optimal_reference(ctx, attempts))
                if refs[0] is not None and self.scenario.energy_kwh is not None:
                    # the optimal allocation meets the budget (its reference, a solved run of the same
                    # scenario, checked it), so the causal starts run uncapped: the check of a causal
                    # budget is the optimal allocation's least energy (_check_bound), which that run
                    # has passed. (A time bound stays capped and checked: the causal minimum time can
                    # lie above a bound the optimal allocation meets, and it is an ordinary causal solve.)
                    ctx.bound_checked.add(id(self))
            return refs[0]

        def start(label: str, guess, lam=None, seq=final) -> _Attempt | None:
            z0 = guess if isinstance(guess, np.ndarray) else self._pack(guess)
            a = self._continuation(label, z0, ctx, seq, attempts, lam, iter_cap=cap())
            if (a is not None and not a.ok and not ctx.stopped() and cap() is not None
                    and self.scenario.energy_kwh is not None and not refs):
                # a causal budget whose start stopped at the cap (a Pareto front's warm start from a
                # neighbour with a larger budget, say; causal starts take hundreds of iterations, 346-865
                # on the Norisring): the optimal reference decides (one optimal solve; it raises for a
                # budget no optimal run, so no causal run, can meet) and the start goes on uncapped
                if reference() is not None and not ctx.stopped():
                    a = self._continuation(f"{label} (continued)", a.z, ctx, final, attempts)
                if a is None or a.ok or ctx.stopped() or cap() is None:
                    return a
            if a is not None and not a.ok and not ctx.stopped() and cap() is not None:
                run = self._check_bound(ctx)  # raises for a bound no run of any allocation can meet
                if run is None or ctx.stopped():
                    return a
                a = self._continuation(f"from the {ctx.bound_check['kind']} run", self._pack(self._guess_from(run)),
                                       ctx, final, attempts)
            elif a is not None and not a.ok and len(seq) == 1 and not ctx.stopped():  # retry by continuation
                a = self._continuation(f"{label} (retry)", z0, ctx, chain, attempts, lam)
            if a is not None and a.ok and self.bounded:
                ctx.bound_checked.add(id(self))  # a causal run meets the bound: later starts are not capped
            return a

        finals: list[_Attempt | None] = []
        if warm_start is not None:
            is_causal = (warm_start.scenario or {}).get("allocation") == "causal"
            z0, lam = self._warm_point(warm_start)
            finals.append(start("warm start", z0, lam, final if is_causal else chain))
            if finals[-1] is not None and finals[-1].ok and not opt.keep_best:
                return finals
        for name in opt.causal_starts:
            if ctx.stopped():
                break
            if name == "from-optimal":
                ref = reference()
                if ref is not None:
                    finals.append(start("from optimal", self._with_energy(guess_from_trajectory(self.grid, ref))))
            elif name == "from-guess":
                finals.append(start("from point mass", self.point_mass_guess()))
            else:
                finals.append(start("continuation", self.point_mass_guess(), seq=chain))
        return finals

    def _optimal_reference(self, ctx: _Context, attempts: list) -> Trajectory | None:
        """The optimal-allocation solution of the same scenario (a start for the causal one)."""
        sub = MinTimeProblem(self.scenario.replace(allocation="optimal"))
        sub.reference_of_causal = True
        sub_attempts: list[_Attempt] = []
        ref = sub._solve_optimal(ctx, None, sub_attempts)
        attempts.extend(replace(a, label=f"optimal: {a.label}") for a in sub_attempts)
        good = [a for a in ref if a.ok]
        if not good or ctx.stopped():
            return None
        from .output import trajectory_from_solution

        return trajectory_from_solution(sub, good[-1].z, good[-1].eps, SolverStats(), full=True)

    def _guess_from(self, traj: Trajectory) -> dict[str, np.ndarray]:
        """A warm-start guess from a result of this scenario's kind (segment results skip the run-in)."""
        g = self.grid
        if g.timed_from and traj.stats.extra.get("timed_from_node"):
            return self._with_energy(guess_from_trajectory(g, traj, float(g.s_m[g.timed_from]), self.point_mass_guess()))
        return self._with_energy(guess_from_trajectory(g, traj))


def _sum_timing(attempts: list[_Attempt]) -> dict:
    """Where the solver time went, summed over the IPOPT runs of a solve.

    ``evaluations_s``: function and derivative evaluations (CasADi's ``t_wall_nlp_*``);
    ``callback_s``: the iteration hook; ``internal_s``: the rest of IPOPT's time (the linear
    solves with MUMPS, the line search, bookkeeping); ``solver_s``: all of it.
    """
    tot: dict[str, float] = {}
    for a in attempts:
        for k, v in a.timing.items():
            if k.startswith("t_wall_"):
                tot[k] = tot.get(k, 0.0) + v
    solver = sum(a.wall_s for a in attempts)
    ev = sum(v for k, v in tot.items() if k.startswith("t_wall_nlp_"))
    cb = tot.get("t_wall_callback_fun", 0.0)
    out = {k[len("t_wall_"):] + "_s": round(v, 4) for k, v in tot.items()}
    out.update(solver_s=round(solver, 4), evaluations_s=round(ev, 4), callback_s=round(cb, 4),
               internal_s=round(max(solver - ev - cb, 0.0), 4))
    return out


def nlp_solution(traj: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(z, lam_x, lam_g) of a result this process solved: the scaled decision vector and IPOPT's
    multipliers (for post-optimal analysis, e.g. ``core.study.sensitivity``), else None."""
    hit = _DUALS.get(traj)
    return None if hit is None else (hit[1].copy(), hit[2].copy(), hit[3].copy())
