"""The safety paper's closed-loop tests (section 6) on the rich plant, as named scenarios.

One list for the page that reports them (``docs/closedloop.py`` -> ``docs/closedloop.md``) and for
the test that checks the paper's claims and the page's headline table against fresh runs
(``tests/test_closedloop_paper.py``).

* Fig. 7: the DLC at 80 km/h on mu = 1, feedforward only against feedforward + feedback, both
  side-slip policies (zero side slip, zero yaw rate);
* Figs 10-11: the DLC at 80 km/h on mu = 0.35 with the controller assuming 1.0, the front-steer-only
  car with a path-following driver (``driver-2ws``) against the 4WIM + 4WS sliding-mode car;
* motor faults in the DLC (a fault at 2.0 s, in the first lane change) and the L90;
* the L90 with zero and with high side slip.
"""
from __future__ import annotations

import math
from typing import Any

from ..closedloop import ClosedLoopScenario, run_outcome
from ..control import ReferenceOptions

ZERO_YAW = ReferenceOptions(policy="zero-yaw")
L90 = dict(track="l90", speed_profile="point-mass", speed_kmh=90.0, accel_max_g=0.6)
L90_BETA = ReferenceOptions(sideslip_rad=math.radians(-10.0), sideslip_window_m=(70.0, 132.8))
LOW = dict(mu_true=0.35, mu_estimate=1.0)
DLC_FAULT_S = 2.0
"""Fault time in the DLC: the CoG is about 44 m in, at the end of the first lane change."""
L90_FAULT_S = 3.0
"""Fault time in the L90: braking into the corner."""

RUNS: dict[str, tuple[str, ClosedLoopScenario]] = {
    "dlc-fb": ("DLC 80 km/h, mu 1, zero slip, FF + FB", ClosedLoopScenario(plant="rich")),
    "dlc-ff": ("DLC 80 km/h, mu 1, zero slip, FF only", ClosedLoopScenario(plant="rich", feedback=False)),
    "dlc-fb-zy": ("DLC 80 km/h, mu 1, zero yaw, FF + FB", ClosedLoopScenario(plant="rich", reference=ZERO_YAW)),
    "dlc-ff-zy": ("DLC 80 km/h, mu 1, zero yaw, FF only",
                  ClosedLoopScenario(plant="rich", feedback=False, reference=ZERO_YAW)),
    "low-4ws": ("DLC 80 km/h, mu 0.35 (est. 1.0), 4WIM+4WS sliding mode", ClosedLoopScenario(plant="rich", **LOW)),
    "low-2ws": ("DLC 80 km/h, mu 0.35 (est. 1.0), driver-2ws",
                ClosedLoopScenario(plant="rich", controller="driver-2ws", **LOW)),
    "high-2ws": ("DLC 80 km/h, mu 1, driver-2ws", ClosedLoopScenario(plant="rich", controller="driver-2ws")),
    "l90": ("L90 0.6 g, zero slip", ClosedLoopScenario(plant="rich", **L90)),
    "l90-beta": ("L90 0.6 g, beta_r = -10 deg mid-corner", ClosedLoopScenario(plant="rich", reference=L90_BETA, **L90)),
}
"""Runs of the reproduction, by key: (label, scenario)."""

FAULTS = (("rl:lost", 0.05), ("rl:lost", math.inf), ("fl:lost", 0.05), ("rr:derated:0.3", 0.05),
          ("rl:stuck:300", 0.05))
"""Single-motor faults of the faults table: (fault without its time, detection delay)."""


def fault_runs() -> dict[str, tuple[str, ClosedLoopScenario]]:
    """The faults table's runs: each fault of :data:`FAULTS` in the DLC and in the L90 (rich plant, qp12)."""
    out = {}
    for base, t_f, kw in (("dlc", DLC_FAULT_S, {}), ("l90", L90_FAULT_S, L90)):
        for spec, det in FAULTS:
            told = "never told" if math.isinf(det) else f"told after {det:g} s"
            key = f"{base}-{spec.replace(':', '-')}-{'untold' if math.isinf(det) else 'told'}"
            out[key] = (f"{base.upper()} {spec}@{t_f:g} s, {told}",
                        ClosedLoopScenario(plant="rich", faults=(f"{spec}@{t_f:g}",), fault_detect_s=det, **kw))
    return out


HEADLINE = ("dlc-fb", "dlc-ff", "dlc-fb-zy", "dlc-ff-zy", "low-4ws", "low-2ws", "dlc-rl-lost-told")
"""The runs of the page's headline table (the issue's claims), checked by the tests."""


def summary(traj) -> dict[str, Any]:
    """The headline figures of a closed-loop run."""
    e = traj.stats.extra
    return {"outcome": run_outcome(e), "cone_hits": e.get("cone_hits"), "min_margin_m": e.get("min_cone_margin_m",
                                                                                          e["min_road_margin_m"]),
            "max_abs_n_m": e["max_abs_n_m"], "max_beta_deg": e["max_beta_deg"],
            "max_yaw_rate_error_degps": e["max_yaw_rate_error_degps"], "max_friction_use": e["max_friction_use"]}


HEADLINE_COLUMNS = ("outcome", "cone_hits", "min_margin_m", "max_abs_n_m", "max_beta_deg", "max_yaw_rate_error_degps")
"""Columns of the headline table, in order; numbers are written with 2 decimals (beta, yaw rate: 1)."""


def headline_row(key: str, label: str, s: dict[str, Any]) -> str:
    """One markdown row of the headline table."""
    hits = "-" if s["cone_hits"] is None else str(s["cone_hits"])
    return (f"| `{key}` | {label} | {s['outcome']} | {hits} | {s['min_margin_m']:.2f} | {s['max_abs_n_m']:.2f} "
            f"| {s['max_beta_deg']:.1f} | {s['max_yaw_rate_error_degps']:.1f} |")


def parse_headline(md: str) -> dict[str, dict[str, Any]]:
    """Read the headline table back from the page (between its ``headline`` markers)."""
    start, end = md.index("<!-- headline:begin -->"), md.index("<!-- headline:end -->")
    out = {}
    for line in md[start:end].splitlines():
        if not line.startswith("| `"):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        key = cells[0].strip("`")
        out[key] = {"outcome": cells[2], "cone_hits": None if cells[3] == "-" else int(cells[3]),
                    "min_margin_m": float(cells[4]), "max_abs_n_m": float(cells[5]), "max_beta_deg": float(cells[6]),
                    "max_yaw_rate_error_degps": float(cells[7])}
    return out


__all__ = ["FAULTS", "HEADLINE", "HEADLINE_COLUMNS", "RUNS", "fault_runs", "headline_row", "parse_headline", "summary"]
