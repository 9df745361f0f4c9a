"""The Scenario tab: track (or upload), powertrain, allocation, entry speed, μ, step, limits, the
energy model (off / account / budget), a motor fault (closed loop ``WHEEL:KIND@T_S``, minimum time
``WHEEL:lost`` / ``WHEEL:derated:F``); Solve / Cancel and this browser's own job status.

Per-browser jobs: the status line and the progress bar follow only the job this browser
submitted (or joined: the identical request already queued or running elsewhere). Other
browsers' jobs appear only as a queue position ("waiting: 1 job ahead"); the status always
ends in the job's final state. Only the browser that submitted a job can cancel it.
"""
from __future__ import annotations

import hashlib
from typing import Any

from app.dashboard.fields import CheckedNumber, error_md, esc
from app.dashboard.guard import upload_file_name, user_message
from app.dashboard.jobs import CANCELLED, DONE, FAILED, QUEUED, RUNNING, Job
from app.dashboard.runs import Run
from app.dashboard.solvejob import (
    CLOSED_LOOP_CONTROLLERS,
    CLOSED_LOOP_PLANTS,
    CLOSED_LOOP_VEHICLE,
    ENERGY_MODES,
    ENERGY_RANGE_KWH,
    LIMITS,
    MINTIME_ALLOCATIONS,
    ONLINE_PREFIX,
    POWERTRAINS,
    RequestError,
    SolveRequest,
)
from app.dashboard.tabs.base import Tab
from core.faultcheck import MINTIME_FAULT_SYNTAX
from core.params import MU_MAX, V0_RANGE_KMH

UPLOAD_PREFIX = "upload: "
MAX_UPLOAD_BYTES = 20_000_000
GENERATOR_FIRST = ("hairpin", "corner-90", "corner-130", "corner-180", "l90", "dlc", "monaco-last900")
#: GUI ranges (narrower than what :class:`SolveRequest` accepts: what is sensible to ask for here);
#: the entry speed and the friction take the solver's own (core.params.V0_RANGE_KMH, MU_MAX), so
#: the field refuses what the scenario would, and nothing it accepts.
DS_RANGE_M = (0.5, 20.0)
WIDTH_RANGE_M = (2.0, 30.0)
FAULT_HINTS = {
    "closed loop": "closed loop: WHEEL:KIND@T_S, e.g. rl:lost@2, fr:derated:0.5@1 (Limits motors), "
                   "rr:stuck:300@1 (allocator told 0.05 s later); empty: none",
    "minimum time": f"minimum time: {MINTIME_FAULT_SYNTAX} for the whole run, no @time, e.g. rl:lost, "
                    "fr:derated:0.5 (Limits motors, optimal allocation, wheel motors); empty: none",
}
"""The Motor fault field's hint in each mode: the syntax that applies."""


def track_choices() -> list[str]:
    """Generators and segments first, then the bundled circuits."""
    from core.track import track_names

    names = track_names()
    first = [n for n in GENERATOR_FIRST if n in names]
    return first + [n for n in names if n not in first]


def allocation_choices(closed: bool) -> tuple[str, ...]:
    """Minimum-time allocations always; the closed-loop (``online ...``) ones on open tracks only."""
    from app.dashboard.solvejob import ALLOCATIONS

    return MINTIME_ALLOCATIONS if closed else ALLOCATIONS


class ScenarioTab(Tab):
    title = "Scenario"
    icon = "adjustments"

    def __init__(self, session) -> None:
        super().__init__(session)
        self.job: Job | None = None
        """This browser's latest job (submitted or joined)."""
        self._uploads: dict[str, tuple[str, Any]] = {}
        self._track_cache: dict[str, Any] = {}
        self._closed = False
        self._refused_status = False
        """The status line shows a refused field (cleared once every field is valid again)."""

    # construction --------------------------------------------------------------------
    def build(self) -> None:
        gui = self.gui
        choices = track_choices()
        self.w_track = gui.add_dropdown("Track", choices, initial_value="hairpin" if "hairpin" in choices else choices[0])
        self.w_upload = gui.add_upload_button("Upload track (CSV / GeoJSON)", icon="upload", mime_type="*/*",
                                              hint="TUM CSV with the header x_m,y_m,w_tr_right_m,w_tr_left_m "
                                                   "(with or without '# '), or a GeoJSON centre line")
        self.f_width = CheckedNumber(gui, "GeoJSON width [m]", 8.0, *WIDTH_RANGE_M, 0.5, "m",
                                     on_change=self._field_fixed)
        self.w_track_info = gui.add_markdown("")
        self.w_upload_msg = gui.add_markdown("", visible=False)
        self.w_powertrain = gui.add_dropdown("Powertrain", POWERTRAINS, initial_value="4wim-2ws")
        self.w_allocation = gui.add_dropdown("Allocation", allocation_choices(False), initial_value="optimal",
                                             hint="optimal / causal: minimum-time solve; online …: "
                                                  "closed-loop simulation with that online allocator (open tracks)")
        self.w_mode_info = gui.add_markdown("")
        self.w_plant = gui.add_dropdown("Plant", CLOSED_LOOP_PLANTS, initial_value="design", disabled=True,
                                        hint="closed loop: design = the controller's model; rich = suspension, tyre "
                                             "relaxation, actuator lags, sensor delay/noise, other parameters")
        self.w_controller = gui.add_dropdown("Controller", CLOSED_LOOP_CONTROLLERS, initial_value="sliding-mode",
                                             disabled=True, hint="closed loop: 4WIM+4WS sliding mode, or front steer "
                                                                 "only from a pure-pursuit driver (driver-2ws)")
        self.w_fault = gui.add_text("Motor fault", initial_value="", hint=FAULT_HINTS["minimum time"])
        self.w_fault_msg = gui.add_markdown("", visible=False)
        self.fault_error: str | None = None
        """Why the Motor fault field is refused with the other settings (shown under it), else None."""
        self.f_v0 = CheckedNumber(gui, "Entry speed [km/h]", 100.0, *V0_RANGE_KMH, 5.0, "km/h",
                                  on_change=self._field_fixed)
        self.f_mu = CheckedNumber(gui, "Friction μ", 1.0, 0.0, MU_MAX, 0.05, "", lo_open=True,
                                  on_change=self._field_fixed)
        self.f_ds = CheckedNumber(gui, "Step ds [m]", 5.0, *DS_RANGE_M, 0.5, "m", on_change=self._field_fixed,
                                  hint="grid step of the minimum-time problem")
        self.w_limits = gui.add_dropdown("Limits", LIMITS, initial_value="friction",
                                         hint="friction: tyres only; motors: 777 N m / 36 kW per motor as well")
        self.w_energy = gui.add_dropdown("Energy", ENERGY_MODES, initial_value="off",
                                         hint="off: no energy model; account: motor losses, regeneration and battery "
                                              "energy (docs/energy.md); budget: minimum time with at most the budget")
        self.f_energy = CheckedNumber(gui, "Energy budget [kWh]", 0.5, *ENERGY_RANGE_KWH, 0.01, "kWh",
                                      hint="net battery energy of the manoeuvre or lap", on_change=self._field_fixed)
        self.f_energy.disabled = True
        self.w_solve = gui.add_button("Solve", icon="player-play", color="red")
        self.w_cancel = gui.add_button("Cancel", icon="x", disabled=True, hint="cancel this browser's job")
        self.w_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.w_status = gui.add_markdown("")

        self.w_track.on_update(lambda e: self._on_track_change(preview=e.client is not None))
        self.w_allocation.on_update(lambda e: self._on_allocation())
        self.w_energy.on_update(lambda e: self._on_allocation())
        for w in (self.w_fault, self.w_limits, self.w_powertrain, self.w_controller):
            w.on_update(lambda e: self._check_fault())
        self.w_upload.on_upload(self._on_upload)
        self.w_solve.on_click(lambda e: self.solve())
        self.w_cancel.on_click(lambda e: self.cancel())
        self._on_track_change(preview=False)

    @property
    def fields(self) -> list[CheckedNumber]:
        budget = self.w_energy.value == "budget" and not self.w_allocation.value.startswith(ONLINE_PREFIX)
        return [self.f_width, self.f_v0, self.f_mu, self.f_ds] + ([self.f_energy] if budget else [])

    def _field_fixed(self, value: float | None = None) -> None:
        """A field took a valid value (or a refused one stopped applying: the energy budget once
        the energy mode is not "budget"): a "not solved: <field> refused" status no longer applies
        once no field in use is refused (like an upload error once a good track is chosen)."""
        if self._refused_status and not any(f.error for f in self.fields) and not self.fault_error:
            self._refused_status = False
            self.w_status.content = ""

    def _on_allocation(self) -> None:
        online = self.w_allocation.value.startswith(ONLINE_PREFIX)
        self.w_powertrain.disabled = online
        self.f_ds.disabled = online
        self.w_energy.disabled = online  # the energy options are the minimum-time problem's
        self.f_energy.disabled = online or self.w_energy.value != "budget"
        for w in (self.w_plant, self.w_controller):
            w.disabled = not online
        self.w_fault.hint = FAULT_HINTS["closed loop" if online else "minimum time"]
        self._check_fault()
        if online:
            name = self.w_allocation.value[len(ONLINE_PREFIX):]
            self.w_mode_info.content = (
                f"Closed loop (safety paper §6): the sliding-mode controller follows the centre line at the "
                f"entry speed and the **{esc(name)}** allocator sets the torques and the four steer angles "
                f"(vehicle {CLOSED_LOOP_VEHICLE}; powertrain and step do not apply).")
        elif self._closed:
            self.w_mode_info.content = ("Closed-loop runs (online allocators) need an open track with a start and "
                                        "an end (hairpin, corners, l90, dlc): not offered on this closed track.")
        else:
            self.w_mode_info.content = ""

    def _fault_request_fields(self) -> dict[str, Any]:
        """What the Motor fault is checked with: the fault and the settings its rules depend on."""
        online = self.w_allocation.value.startswith(ONLINE_PREFIX)
        out = {"allocation": self.w_allocation.value, "limits": self.w_limits.value, "fault": self.w_fault.value.strip()}
        if online:
            out["controller"] = self.w_controller.value
        else:
            out["powertrain"] = self.w_powertrain.value
        return out

    def _check_fault(self) -> None:
        """Check the Motor fault against the mode, allocation, limits and powertrain with the request's
        own rules (:class:`SolveRequest`: core's for a minimum-time solve), and show a refusal under it."""
        try:
            SolveRequest(**self._fault_request_fields())
        except RequestError as exc:
            msg = str(exc)
            self.fault_error = f"Motor {msg}" if msg.startswith("fault") else f"Motor fault: {msg}"
        else:
            self.fault_error = None
        self.w_fault_msg.content = error_md(self.fault_error) if self.fault_error else ""
        self.w_fault_msg.visible = self.fault_error is not None
        self._field_fixed()

    # tracks --------------------------------------------------------------------------
    def resolve_track(self) -> tuple[str, str, Any]:
        """(request track string, display label, Track) of the current choice; raises TrackError."""
        from core.track import load_track

        choice = self.w_track.value
        if choice.startswith(UPLOAD_PREFIX):
            path, track = self._uploads[choice]
            return path, choice[len(UPLOAD_PREFIX):], track
        if choice not in self._track_cache:
            self._track_cache[choice] = load_track(choice)
        return choice, choice, self._track_cache[choice]

    def _on_track_change(self, preview: bool = True) -> None:
        try:
            _, label, tr = self.resolve_track()
        except Exception as exc:  # TrackError and anything the loader raises
            self.w_track_info.content = error_md(user_message(exc))
            return
        self.w_upload_msg.visible = False  # a good track is chosen: an old upload error no longer applies
        kind = "closed loop" if tr.closed else "open"
        self.w_track_info.content = (f"{esc(label)}: {tr.length_m:.0f} m, {kind}, "
                                     f"min radius {tr.min_radius_m:.1f} m, {tr.n_points} points")
        self._closed = bool(tr.closed)
        opts = allocation_choices(self._closed)
        if tuple(self.w_allocation.options) != opts:
            cur = self.w_allocation.value
            self.w_allocation.options = opts
            self.w_allocation.value = cur if cur in opts else "optimal"
        self._on_allocation()
        if preview:
            self.session.preview_track(tr)

    def _upload_error(self, msg: str) -> None:
        self.w_upload_msg.content = error_md(msg)
        self.w_upload_msg.visible = True

    def upload_refused(self, filename: str, size: int) -> None:
        """The server dropped an upload while it arrived (over :data:`MAX_UPLOAD_BYTES`, guard.limit_uploads)."""
        self._upload_error(f"{upload_file_name(filename)}: not uploaded: file too large ({size / 1e6:.1f} MB, "
                           f"limit {MAX_UPLOAD_BYTES / 1e6:.0f} MB)")

    def _on_upload(self, event) -> None:
        from core.track import load_track

        f = self.w_upload.value
        name = upload_file_name(f.name)  # a long name keeps its suffix
        suffix = ("." + name.rsplit(".", 1)[-1].lower()) if "." in name else ""
        if suffix not in (".csv", ".geojson", ".json"):
            self._upload_error(f"{f.name}: not uploaded: use a .csv (TUM format) or a .geojson file")
            return
        if len(f.content) > MAX_UPLOAD_BYTES:
            self._upload_error(f"{f.name}: not uploaded: file too large ({len(f.content) / 1e6:.1f} MB, "
                               f"limit {MAX_UPLOAD_BYTES / 1e6:.0f} MB)")
            return
        if suffix != ".csv" and self.f_width.error:
            self._upload_error(f"{f.name}: not uploaded: {self.f_width.error}")
            return
        digest = hashlib.sha256(f.content).hexdigest()[:10]
        path = self.session.dash.uploads_dir / f"{digest}-{name}"
        path.write_bytes(f.content)
        opts = {"width_m": float(self.f_width.value)} if suffix != ".csv" else {}
        try:
            track = load_track(path, **opts)
        except Exception as exc:  # TrackError, or a loader bug: shown, not raised
            msg = user_message(exc).replace(str(path), name).replace(path.name, name)
            self._upload_error(f"not uploaded: {msg}")
            try:
                path.unlink()
            except OSError:
                pass
            return
        label = UPLOAD_PREFIX + name
        self._uploads[label] = (str(path), track)
        opts_list = list(self.w_track.options)
        if label not in opts_list:
            opts_list.insert(0, label)
        self.w_track.options = opts_list
        self.w_track.value = label
        self._on_track_change()
        self.w_upload_msg.content = f"uploaded {esc(f.name)}"
        self.w_upload_msg.visible = True

    # solving -------------------------------------------------------------------------
    def request(self) -> tuple[SolveRequest, Any]:
        """The request the widgets describe; raises RequestError (a refused field) or TrackError."""
        self._check_fault()
        bad = [f.error for f in self.fields if f.error] + ([self.fault_error] if self.fault_error else [])
        if bad:
            self._refused_status = True
            raise RequestError(f"not solved: {bad[0]}")
        track_str, label, track = self.resolve_track()
        if self.w_allocation.value.startswith(ONLINE_PREFIX) and track.closed:
            raise RequestError("closed-loop runs need an open track (hairpin, corners, l90, dlc)")
        req = SolveRequest(
            track=track_str, track_label=label if track_str != label else "",
            powertrain=self.w_powertrain.value, allocation=self.w_allocation.value,
            v0_kmh=float(self.f_v0.value), mu=float(self.f_mu.value), ds_m=float(self.f_ds.value),
            limits=self.w_limits.value, track_width_m=float(self.f_width.value), fault=self.w_fault.value.strip(),
            **({"plant": self.w_plant.value, "controller": self.w_controller.value}
               if self.w_allocation.value.startswith(ONLINE_PREFIX) else
               {"energy": self.w_energy.value, "energy_kwh": float(self.f_energy.value)}),
        )
        return req, track

    def solve(self) -> None:
        s = self.session
        self._refused_status = False
        try:
            req, track = self.request()
        except Exception as exc:  # RequestError, TrackError: shown in the GUI
            self.w_status.content = error_md(user_message(exc))
            return
        cached = s.dash.store.for_request(req)
        if cached is not None:
            self.w_status.content = f"cached: {cached.outcome.badge_html()} {esc(cached.title)}"
            s.select_run(cached, s.default_compares(cached))
            return
        joined = s.dash.jobs.join(req, s.client_id)
        if joined is not None:
            self.job = joined
            self.on_job(joined, None)
            return
        self.job = s.dash.submit(req, owner=s.client_id, track=track)
        self.on_job(self.job, None)

    def cancel(self) -> None:
        self.cancel_own_job(self.job, "job")

    def on_job(self, job: Job, run: Run | None) -> None:
        """Any job changed state: show this browser's own job, or its place in the queue."""
        if getattr(job.request, "kind", "solve") != "solve":
            return  # a sweep or a sensitivity: the Study tab's
        s = self.session
        mine = job.concerns(s.client_id)
        if not mine and job.owner is None and (self.job is None or self.job.owner is None):
            mine = True  # the server's own start-up solve: everyone follows it until they solve themselves
            self.job = job
        if mine and self.job is not job and (self.job is None or self.job.final or job.id > self.job.id):
            self.job = job
        j = self.job
        if j is None:
            return
        self._show(j)
        if job is j and job.final and job.state == DONE and run is not None:
            if job.owner == s.client_id or job.concerns(s.client_id) or s.run is None or job.owner is None:
                s.select_run(run, s.default_compares(run))

    def _show(self, j: Job) -> None:
        s = self.session
        self.w_cancel.disabled = j.final or j.owner != s.client_id
        if j.state == QUEUED:
            ahead = s.dash.jobs.jobs_ahead(j)
            self.w_progress.visible = True
            self.w_progress.value = 0.0
            who = "" if j.owner == s.client_id else " (joined another browser's identical job)"
            self.w_status.content = (f"waiting: {ahead} job{'s' if ahead != 1 else ''} ahead · {esc(j.request.label)}{who}"
                                     if ahead else f"starting: {esc(j.request.label)}{who}")
            return
        if j.state == RUNNING:
            self.w_progress.visible = True
            self.w_progress.value = 100.0 * j.fraction
            self.w_status.content = esc(j.summary())
            return
        self.w_progress.visible = False
        if j.state == DONE:
            run = s.dash.store.for_request(j.request)
            if run is not None:
                o = run.outcome
                self.w_status.content = f"{o.badge_html()} {esc(j.summary())}" if o.completed else \
                    f"{o.badge_html()} {esc(j.request.label)}" + (f" · {esc(o.detail)}" if o.detail else "")
            else:
                self.w_status.content = error_md(j.summary())
        elif j.state == FAILED:
            self.w_status.content = error_md(j.summary())
        elif j.state == CANCELLED:
            self.w_status.content = f"⏹ {esc(j.summary())}"


__all__ = ["ScenarioTab", "track_choices", "allocation_choices", "UPLOAD_PREFIX"]
