"""What makes the dashboard's first screen quick in a browser rendering WebGL in software.

Profiled in headless Chromium with SwiftShader (Chrome DevTools Protocol: tracing, JS CPU
profile; ``benchmarks/dashboard.py`` gives the figures), the first screen cost the browser:

* **viser's default environment map**: the client decodes an HDR JPEG, turns it into a
  prefiltered radiance map (PMREM: many full-screen blur passes) and keeps the 3D canvas at 5 %
  opacity until it has faded in over 5 rendered frames. In software WebGL that was one GPU
  flush of 12 s (of a 41 s first screen, under load) after the first frame. The dashboard's
  materials are flat-shaded colours, so an ambient light of the same strength replaces it
  (screenshots side by side look the same, the road a shade greyer);
* **the default lights' shadow maps** (three cascades rendered every frame, while nothing in
  the dashboard's scene casts a shadow);
* **the plots drawn in the same burst as the GUI and the scene**: plotly.js evaluation and
  8-11 plots drawn (SVG layout: a third of the page's JavaScript time) held back the hint, the
  readout and the car until all plots were drawn. The plots now go out once the browser
  reports its first frame drawn (:data:`PAINTED_NOTE` through the session's hidden field,
  :mod:`app.dashboard.browser`), or after :data:`PLOTS_FALLBACK_S` without that report (a
  background tab draws no frames); plotly.js goes out with them.

* **the scene's shader programs**: SwiftShader compiles each WebGL program on the CPU before
  the first frame. Skipping the whole 3D scene took 1.2-1.3 s off the first useful frame (the
  car, road and lines being what that frame is for); drawing the meshes with three.js'
  ``MeshToonMaterial`` (viser's ``toon3``; flat colours, as the dashboard's are) instead of its
  physically based ``MeshStandardMaterial`` about 0.55 s, and building the per-wheel overlays
  (friction circles, force arrows, torque bars, fault rings, the torque-share label) hidden, so
  that their programs compile only when they are shown with the plots, about 0.35 s more
  (median of 4 cold starts each, interleaved, load 2: 4.31 s -> 3.75 s -> 3.42 s from the page
  opening to the first useful frame; a one-off probe on 2026-12-23, vm, AMD EPYC, 2 cores, built
  on ``benchmarks/dashboard.py``'s cold start with the scene's calls switched off one kind at a
  time: ``benchmarks/dashboard.py`` itself measures the whole first screen against the former one).

* **the server's own start**: ``torquelab serve`` answered HTTP 1.1-1.3 s after it started, having
  imported the solver side (jobs, runs, the scene, ``core``, casadi and SciPy: 0.7 s) and the
  session's modules first. viser's server now starts first (``app.dashboard`` imports only the
  standard library and this module), the rest while the browser loads viser's page: HTTP at
  0.5 s, the first useful frame 0.8 s sooner (4.71 -> 3.91 s from serve, median of 4 cold
  starts each, interleaved, load ~2; the same one-off probe, this commit against its parent).

* **what the first frame does not need** (2026-12-24, traced with CDP, vm, AMD EPYC, 2 cores): the
  road's edges, centre dashes and start line and the racing lines were viser's world-unit lines
  (three.js' ``LineMaterial``: a core and an alpha-blended fringe program each, solid and with
  vertex colours); they are now flat meshes in the car's material (:func:`mesh_lines`, one program
  already compiled for the car). viser mounts every tab's widgets, shown or not (Mantine's tabs
  keep their panels mounted): the tabs but the first are built with the plots (:func:`defer_tabs`;
  since 2026-12-25 the first, Scenario, at the first frame's report: see below).
  The ground grid (a shader over every pixel of the canvas) is built hidden and shown with the
  overlays. viser's 160 ms panel ease redrew the scene at each step while the controls panel
  appeared (:data:`NO_DOCK_EASE_JS`). Together: 4.21 -> 3.94 s from serve to the first useful
  frame (median of 8 cold starts each, interleaved, load 1.7-2.4; faster in 7 of the 8 pairs;
  the browser's CPU time to that frame 6.25 -> 5.96 s). One at a time, the differences were
  within the noise of 4-5 cold starts.

* **the server's start-up work beside the browser** (2026-12-24/25, vm, AMD EPYC, 2 cores): while
  the browser loaded viser's page and drew the first screen, the server imported SciPy (0.34 s, for
  ``core.track``'s spline fit, which the dashboard does not use to start: now imported where a
  spline is fitted), read 13 icons opening viser's icon zip once per icon (0.32 s; now opened once:
  :func:`warm_icons`), started the solver's worker process (numpy, casadi and the model, at the
  lowest CPU priority) and built the example's figures (both now held back until no browser is
  drawing its first screen: ``Dashboard._warm_up``, :data:`DEFER_IDLE_S`, :data:`DEFER_MAX_S`; a
  solve asked for sooner starts the worker itself); and the Scenario tab's widgets were part of
  the first screen (0.1-0.2 s of the browser's time after the connect, in-process probes). They
  now go out, with the overlays, at the browser's report of its first frame, in a burst of their
  own, and plotly.js, the figures and the other tabs at its next report: sent in one burst with
  the figures, the tab appeared only 1.1-1.3 s after the first frame, once the browser had
  evaluated plotly.js and drawn the plots; on their own 0.4 s after it (in-process probes of 4
  cold browsers each, the plots at the same time either way). All of it but the two bursts against the former code, cold
  starts interleaved (10 each, load 1.2-3.2, a one-off probe): 3.28 -> 2.76 s from serve to the
  first useful frame (medians; every plot drawn 4.71 -> 4.03 s); all of it, in
  ``benchmarks/dashboard.py --before 7ee97fa`` (6 each, 2026-12-25 01:01, a slower moment of the
  machine: viser's bare page 1.70 s against 1.44 s in the run before): 3.79 -> 3.69 s, every plot
  5.50 -> 6.26 s; again at 01:13 (bare page 1.53 s): 3.87 -> 3.41 s, every plot 5.48 -> 5.82 s;
  at 02:26 (bare page 1.19 s): 3.28 -> 3.18 s, from the page opened 2.81 -> 2.57 s (the goal's
  origin: docs/dashboard.md), every plot 4.96 -> 5.16 s.
  A gain of a few tenths, near the noise of one run of 6. The worker's deferral alone was within the noise
  (three interleaved runs of 8: 3.72 -> 3.62, 3.51 -> 3.55, 3.36 -> 3.12 s).

  What is left is mostly viser's: a viser page whose one line of text is built per browser (in
  ``on_client_connect``, as the dashboard's GUI must be: each browser has its own run, playback
  and jobs) shows it 1.7 s after the page opened, 2.3 s after its server started (median of 5,
  same probe), because viser calls ``on_client_connect`` only once the browser has sent its first
  camera message, i.e. after its own bundle, React tree and 3D canvas are up. The 3 s goal leaves
  the dashboard's GUI and scene about 0.7 s in software WebGL, where each drawn frame is read
  back (``glReadPixels``) for the software compositor: 0.2-0.5 s per frame of the first screen.

``TORQUELAB_FIRST_SCREEN=viser`` restores the former behaviour (viser's environment map and
shadowed lights, plotly.js first and the plots with the first frame, no icons read at start-up,
physically based materials and the overlays drawn with the first frame, the server started
after the solver side, world-unit lines, the grid and every tab built at once, viser's panel ease):
the same-run baseline of the dashboard benchmark.
"""
from __future__ import annotations

import os
import threading

ENV = "TORQUELAB_FIRST_SCREEN"
"""Environment variable: ``fast`` (default) or ``viser`` (the former first screen, for comparison)."""
PLOTS_FALLBACK_S = 5.0
"""Seconds after a browser connected when its plots are sent even without its first-frame report."""
AMBIENT_INTENSITY = 1.0
"""Strength of the ambient light that stands in for viser's default environment map (intensity 1)."""
DEFER_IDLE_S = 2.0
"""Seconds after the start with no page asked for after which the solver's worker starts (and the
example's figures are built) anyway; once a page has been asked for, they wait for a browser's first
frame drawn (its plots released), at most :data:`DEFER_MAX_S` after the last request. The worker's
start (a Python process importing numpy, casadi and the model, at the lowest CPU priority) and the
figures, built while the browser drew its first screen, took about 0.5 s off the first useful frame
on 2 cores when they were held back (``benchmarks/dashboard.py``)."""
DEFER_MAX_S = 10.0
"""Seconds after the last request by when the deferred start-up work runs even if no browser said
it drew its first frame (a background tab draws none)."""
PAINTED_NOTE = "painted"
"""What the browser writes into the session's hidden field once it has drawn its first frame."""


NO_DOCK_EASE_JS = (
    "(function () { if (document.getElementById('tl-no-dock-ease')) return;"
    " const st = document.createElement('style'); st.id = 'tl-no-dock-ease';"
    " st.textContent = '[data-dock-root] > div, [data-dock-region] { transition: none !important; }';"
    " document.head.appendChild(st); })();"
)
"""Sent first to each browser (``fast``): switches off viser's 160 ms ease of the panels' width and
of the 3D canvas' insets. While it runs, viser resizes the WebGL canvas and redraws the scene on
every animation frame, and the controls panel appearing with the first GUI starts it: in software
WebGL, several full redraws of the first scene (``syncCanvasSize``: 0.27-0.31 s of the page's
JavaScript in the traces). The panels now snap to their width, as with the browser's
"reduce motion" setting, which viser honours the same way."""

FAST_MESH_MATERIAL = "toon3"
"""viser's mesh material for the car, the road and the ghost cars in ``fast`` mode (three.js'
``MeshToonMaterial``: a smaller shader than the default ``standard``, ``MeshStandardMaterial``)."""


class FirstScreenError(ValueError):
    """A bad :data:`ENV` value."""


def mode() -> str:
    """``"fast"`` or ``"viser"`` from :data:`ENV` (anything else is an error naming the value)."""
    v = os.environ.get(ENV, "fast").strip().lower() or "fast"
    if v not in ("fast", "viser"):
        raise FirstScreenError(f"{ENV}={v!r}: use 'fast' or 'viser'")
    return v


def mesh_lines() -> bool:
    """Draw the road's markings and the racing lines as flat meshes in :func:`mesh_material`
    (``fast``) instead of viser's world-unit lines (``viser``): see :class:`app.scene.RunScene`."""
    return mode() == "fast"


def defer_tabs() -> bool:
    """Build the widgets of the controls tabs only once the browser has drawn its first frame
    (``fast``: the first tab at that report, the others with the plots at the next), or all at once
    with the first screen (``viser``): see ``Session.release_controls`` and ``release_plots``."""
    return mode() == "fast"


def mesh_material() -> str:
    """The scene's mesh material: :data:`FAST_MESH_MATERIAL` (``fast``) or viser's ``standard``."""
    return FAST_MESH_MATERIAL if mode() == "fast" else "standard"


def configure_lighting(scene) -> None:
    """Light a viser ``server.scene`` without the environment map and shadow maps (``fast``), or
    leave viser's defaults (``viser``)."""
    if mode() != "fast":
        return
    scene.configure_environment_map(None)
    scene.configure_default_lights(True, cast_shadow=False)
    scene.add_light_ambient("/ambient", intensity=AMBIENT_INTENSITY)


GUI_ICONS = ("player-play", "player-pause", "upload", "x", "send", "steering-wheel", "folder-open", "route",
             "chart-line")
"""The icons of the dashboard's buttons and panels besides its tabs' (``tests/test_dashboard_firstscreen.py``
checks that every ``icon="..."`` in ``app/dashboard`` is here or a tab's)."""


_ICONS_LOCK = threading.Lock()
"""Held while :func:`warm_icons` lends viser's icon reader its opened zip."""


def warm_icons(names) -> None:
    """Read the icons ``names`` into viser's icon cache at start-up. viser opens its 1.9 MB icon zip
    (4000 entries) once per icon on first use: 10 icons took 1.5 s of a 2.0 s connect of the first
    browser under load (cProfile), before any of its GUI went out."""
    import zipfile

    from viser import _icons

    names = tuple(dict.fromkeys(names))
    # viser's reader opens the zip per icon (its central directory read each time: about 25 ms an
    # icon, 0.3 s for the dashboard's 13, beside the browser loading the first screen): for these
    # calls it is handed the zip opened once (viser's lru_cache then keeps each icon's text)
    with zipfile.ZipFile(_icons.ICONS_DIR / "tabler-icons.zip") as opened:
        class _OpenedOnce:
            def __init__(self, *args, **kwargs) -> None:
                pass

            def __enter__(self):
                return opened

            def __exit__(self, *exc) -> bool:
                return False

        with _ICONS_LOCK:
            real = _icons.zipfile
            _icons.zipfile = type("_ZipModule", (), {"ZipFile": _OpenedOnce})
            try:
                for name in names:
                    _icons.svg_from_icon(name)
            finally:
                _icons.zipfile = real
