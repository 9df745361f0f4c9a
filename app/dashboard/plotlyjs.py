"""plotly.js for the dashboard's browsers: the *basic* bundle (scatter, bar, pie), 1.2 MB, instead of
the full 4.8 MB ``plotly.min.js`` that viser sends with a client's first plot.

viser sends plotly.js as one websocket message and the browser evaluates it before it handles the
messages behind it, so the full bundle held back the whole first screen (the GUI, the 3D scene)
by about 3-4 s in headless Chromium with software rendering; the basic bundle holds everything the
dashboard draws (``app.plots`` and the tabs use scatter and bar traces only, which
``tests/test_dashboard_plotlyjs.py`` checks), at the same plotly.js version as the ``plotly``
package's, which writes the figures' JSON.

The bundle is ``assets/js/plotly-basic.min.js`` from the npm package ``plotly.js-basic-dist-min``
(MIT licence, ``assets/js/README.md``). ``TORQUELAB_PLOTLY_BUNDLE=full`` gives the full bundle back
(viser's own behaviour), for figures with trace types outside the basic set.
"""
from __future__ import annotations

import os
import re
from functools import lru_cache
from pathlib import Path

from core.paths import ASSETS_DIR

BUNDLE_PATH: Path = ASSETS_DIR / "js" / "plotly-basic.min.js"
"""The basic bundle shipped in ``assets/``."""
BASIC_TRACE_TYPES = frozenset({"scatter", "bar", "pie"})
"""The trace types the basic bundle draws."""
ENV = "TORQUELAB_PLOTLY_BUNDLE"
"""Environment variable: ``basic`` (default) or ``full`` (viser sends the plotly package's bundle)."""


class PlotlyBundleError(ValueError):
    """The shipped bundle is missing or does not match the plotly package."""


def bundle_choice() -> str:
    """``"basic"`` or ``"full"`` from :data:`ENV` (anything else is an error naming the value)."""
    v = os.environ.get(ENV, "basic").strip().lower() or "basic"
    if v not in ("basic", "full"):
        raise PlotlyBundleError(f"{ENV}={v!r}: use 'basic' or 'full'")
    return v


def bundle_version(source: str) -> str | None:
    """The plotly.js version in a bundle's header comment (``* plotly.js ... v4.1.1``)."""
    m = re.search(r"plotly\.js[^\n]*? v(\d+\.\d+\.\d+)", source[:400])
    return m.group(1) if m else None


@lru_cache(maxsize=1)
def basic_bundle() -> str:
    """The basic bundle's source, read once per process."""
    try:
        return BUNDLE_PATH.read_text(encoding="utf-8")
    except OSError as exc:
        raise PlotlyBundleError(f"plotly.js bundle {BUNDLE_PATH} cannot be read: {exc.strerror}") from None


def send_plotly_js(client) -> str:
    """Queue the basic bundle for ``client`` and tell its viser GUI that plotly.js is there, so
    ``client.gui.add_plotly`` does not send the full bundle. Call it before the client's first
    plot. Returns the bundle sent (``"basic"``), or ``"full"`` when viser's own is left to it
    (chosen by :data:`ENV`, or a viser without the ``_setup_plotly_js`` flag this relies on)."""
    if bundle_choice() == "full" or not hasattr(client.gui, "_setup_plotly_js"):
        return "full"
    if client.gui._setup_plotly_js:
        return "basic"
    from viser._messages import RunJavascriptMessage

    client.gui._websock_interface.queue_message(RunJavascriptMessage(source=basic_bundle()))
    client.gui._setup_plotly_js = True
    return "basic"
