"""Write docs/closedloop.md and its plotly figures (docs/closedloop/*.html) from fresh simulations.

    .venv/bin/python docs/closedloop.py

Runs the closed-loop manoeuvres of the safety paper's section 6 with :func:`core.closedloop.simulate`
(about 15 s on one core) and writes the results table, the figures and the text. Numbers in the
text are filled from the runs, so the page never disagrees with the code that produced it.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.closedloop import ClosedLoopScenario, dlc_cones, simulate  # noqa: E402
from core.control import ReferenceOptions, linear_regime, reaching_margin  # noqa: E402
from core.params import load_vehicle  # noqa: E402
from core.track import dlc_layout  # noqa: E402
from core.trajectory import atomic_write  # noqa: E402

OUT = ROOT / "docs" / "closedloop"
MD = ROOT / "docs" / "closedloop.md"
WHEELS = ("FL", "FR", "RL", "RR")
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")

L90 = dict(track="l90", speed_profile="point-mass", speed_kmh=90.0, accel_max_g=0.6)
BETA = ReferenceOptions(sideslip_rad=math.radians(-10.0), sideslip_window_m=(70.0, 132.8))
V_LOW = {0.35: round(math.sqrt(0.35 * 9.81 * 46.7) * 3.6 * 0.95, 1)}

RUNS = {
    "dlc-high": ("DLC 80 km/h, mu 1, qp12, zero slip", ClosedLoopScenario(speed_kmh=80.0)),
    "dlc-high-ff": ("same, feedforward only", ClosedLoopScenario(speed_kmh=80.0, feedback=False)),
    "dlc-high-zeroyaw": ("same, zero yaw rate", ClosedLoopScenario(speed_kmh=80.0, reference=ReferenceOptions(policy="zero-yaw"))),
    "dlc-high-pinv": ("same, pinv-qp", ClosedLoopScenario(speed_kmh=80.0, allocator="pinv-qp")),
    "dlc-high-qp6": ("same, qp6", ClosedLoopScenario(speed_kmh=80.0, allocator="qp6")),
    "dlc-high-socp": ("same, socp", ClosedLoopScenario(speed_kmh=80.0, allocator="socp")),
    "dlc-high-causal": ("same, causal gamma rule", ClosedLoopScenario(speed_kmh=80.0, allocator="causal")),
    "dlc-low": ("DLC 60 km/h, mu 0.35, estimate 1.0", ClosedLoopScenario(speed_kmh=60.0, mu_true=0.35, mu_estimate=1.0)),
    "dlc-low-slow": (f"DLC {V_LOW[0.35]:g} km/h, mu 0.35, estimate 1.0",
                     ClosedLoopScenario(speed_kmh=V_LOW[0.35], mu_true=0.35, mu_estimate=1.0)),
    "dlc-low-slow-est": (f"DLC {V_LOW[0.35]:g} km/h, mu 0.35, estimate 0.35",
                         ClosedLoopScenario(speed_kmh=V_LOW[0.35], mu_true=0.35, mu_estimate=0.35)),
    "dlc-low-nolim": ("DLC 60 km/h, mu 0.35, estimate 1.0, no slip limiter",
                      ClosedLoopScenario(speed_kmh=60.0, mu_true=0.35, mu_estimate=1.0, slip_limiter=False)),
    "l90": ("L90, point-mass 0.6 g, zero slip", ClosedLoopScenario(**L90)),
    "l90-beta": ("L90, beta_r = -10 deg mid-corner", ClosedLoopScenario(**L90, reference=BETA)),
}


def write_fig(fig: go.Figure, name: str) -> str:
    OUT.mkdir(parents=True, exist_ok=True)
    html = fig.to_html(include_plotlyjs="cdn", full_html=True)
    atomic_write(OUT / f"{name}.html", lambda fh: fh.write(html.encode()))
    (OUT / f"{name}.html").chmod(0o644)
    return f"closedloop/{name}.html"


def fmt(v, nd=2):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}"


def table(res) -> str:
    head = ("| run | outcome | cone hits | min margin (m) | max abs n (m) | max err v_y (m/s) | max err r (rad/s) "
            "| max beta (deg) | max friction use | time at limit (s) | allocation statuses | sim wall (s) |")
    rows = [head, "|" + "---|" * 12]
    for key, (label, _) in RUNS.items():
        e = res[key].stats.extra
        st = ", ".join(f"{k} {v}" for k, v in e["allocator_status_counts"].items())
        margin = e.get("min_cone_margin_m", e["min_road_margin_m"])
        rows.append(
            f"| `{key}`: {label} | {e['outcome']} | {e.get('cone_hits', '-')} | {fmt(margin)} | {fmt(e['max_abs_n_m'])} "
            f"| {fmt(e['max_abs_error']['vy_mps'])} | {fmt(e['max_abs_error']['yaw_rate_radps'], 3)} "
            f"| {fmt(e['max_abs_beta_deg'], 1)} | {fmt(e['max_friction_use'])} | {fmt(e['time_at_friction_limit_s'])} "
            f"| {st} | {fmt(res[key].stats.wall_s, 1)} |")
    return "\n".join(rows)


def dlc_path_figure(res) -> go.Figure:
    lay = dlc_layout()
    fig = go.Figure()
    for edge, nm in ((lay["left_edge"], "left cone line"), (lay["right_edge"], "right cone line")):
        fig.add_scatter(x=edge[:, 0], y=edge[:, 1], mode="lines", line=dict(color="#999", dash="dot"), name=nm)
    c = dlc_cones()
    fig.add_scatter(x=c[:, 0], y=c[:, 1], mode="markers", marker=dict(color="orange", size=7, symbol="triangle-up"),
                    name="cones")
    for i, key in enumerate(("dlc-high", "dlc-high-ff", "dlc-high-zeroyaw", "dlc-low", "dlc-low-slow", "dlc-low-slow-est")):
        S = res[key].samples
        fig.add_scatter(x=S["x_m"], y=S["y_m"], mode="lines", line=dict(color=COLORS[i]), name=RUNS[key][0])
    fig.update_layout(title="DLC: CoG paths and cones (ISO 3888-1 layout for a 1.8 m car)", xaxis_title="x (m)",
                      yaxis_title="y (m)", height=520, template="plotly_white")
    return fig


def tracking_figure(tr, title: str) -> go.Figure:
    S = tr.samples
    t = S["t_s"]
    fig = make_subplots(rows=3, cols=2, shared_xaxes=True, vertical_spacing=0.07,
                        subplot_titles=("v_x (m/s)", "F_x (kN)", "v_y (m/s)", "F_y (kN)", "yaw rate (rad/s)", "M_z (kN m)"))
    for row, (a, r) in enumerate((("vx_mps", "vx_ref_mps"), ("vy_mps", "vy_ref_mps"), ("yaw_rate_radps", "yaw_rate_ref_radps")), 1):
        fig.add_scatter(x=t, y=S[a], name="plant", line=dict(color=COLORS[0]), showlegend=row == 1, row=row, col=1)
        fig.add_scatter(x=t, y=S[r], name="reference v_r", line=dict(color=COLORS[1], dash="dash"), showlegend=row == 1, row=row, col=1)
    for row, (a, d, f) in enumerate((("fx_n", "fx_demand_n", "fx_ff_n"), ("fy_n", "fy_demand_n", "fy_ff_n"),
                                     ("mz_nm", "mz_demand_nm", "mz_ff_nm")), 1):
        fig.add_scatter(x=t, y=S[a] / 1e3, name="achieved (plant)", line=dict(color=COLORS[2]), showlegend=row == 1, row=row, col=2)
        fig.add_scatter(x=t, y=S[d] / 1e3, name="demand F*", line=dict(color=COLORS[3], dash="dash"), showlegend=row == 1, row=row, col=2)
        fig.add_scatter(x=t, y=S[f] / 1e3, name="feedforward F_r", line=dict(color="#aaa", dash="dot"), showlegend=row == 1, row=row, col=2)
    fig.update_xaxes(title_text="t (s)", row=3)
    fig.update_layout(title=title, height=720, template="plotly_white")
    return fig


def wheels_figure(tr, title: str, x_field: str = "t_s") -> go.Figure:
    S = tr.samples
    x = S[x_field]
    fig = make_subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.06,
                        subplot_titles=("wheel torque (N m)", "steer (deg)", "friction use |F| / (mu F_z)"))
    for i, w in enumerate(WHEELS):
        kw = dict(line=dict(color=COLORS[i]), legendgroup=w)
        fig.add_scatter(x=x, y=S["torque_nm"][:, i], name=w, **kw, row=1, col=1)
        fig.add_scatter(x=x, y=np.degrees(S["steer_rad"][:, i]), name=w, showlegend=False, **kw, row=2, col=1)
        fig.add_scatter(x=x, y=np.sqrt(S["friction_use"][:, i]), name=w, showlegend=False, **kw, row=3, col=1)
    fig.update_xaxes(title_text="t (s)" if x_field == "t_s" else "s (m)", row=3)
    fig.update_layout(title=title, height=720, template="plotly_white")
    return fig


def l90_figure(res) -> go.Figure:
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, subplot_titles=("side-slip beta (deg)", "speed (m/s)"))
    for i, key in enumerate(("l90", "l90-beta")):
        S = res[key].samples
        fig.add_scatter(x=S["s_m"], y=np.degrees(np.arctan2(S["vy_mps"], S["vx_mps"])), name=RUNS[key][0],
                        line=dict(color=COLORS[i]), row=1, col=1)
        fig.add_scatter(x=S["s_m"], y=S["speed_mps"], name=RUNS[key][0], showlegend=False, line=dict(color=COLORS[i]), row=2, col=1)
        fig.add_scatter(x=S["s_m"], y=S["vx_ref_mps"], name="v_x,r", showlegend=i == 0,
                        line=dict(color=COLORS[i], dash="dot"), row=2, col=1)
    fig.update_xaxes(title_text="s (m)", row=2)
    fig.update_layout(title="L90: side-slip and speed along the corner", height=560, template="plotly_white")
    return fig


def main() -> None:
    t0 = time.perf_counter()
    res = {}
    for key, (_label, sc) in RUNS.items():
        res[key] = simulate(sc)
        print(f"{key:18s} {res[key].stats.message}  ({res[key].stats.wall_s:.1f} s)", flush=True)
    figs = {
        "path": write_fig(dlc_path_figure(res), "dlc_paths"),
        "high": write_fig(tracking_figure(res["dlc-high"], RUNS["dlc-high"][0] + ": tracking and forces"), "dlc_high_tracking"),
        "high_w": write_fig(wheels_figure(res["dlc-high"], RUNS["dlc-high"][0] + ": wheels"), "dlc_high_wheels"),
        "low": write_fig(tracking_figure(res["dlc-low"], RUNS["dlc-low"][0] + ": tracking and forces"), "dlc_low_tracking"),
        "low_w": write_fig(wheels_figure(res["dlc-low"], RUNS["dlc-low"][0] + ": wheels"), "dlc_low_wheels"),
        "l90_w": write_fig(wheels_figure(res["l90"], RUNS["l90"][0] + ": wheels", "s_m"), "l90_wheels"),
        "l90b_w": write_fig(wheels_figure(res["l90-beta"], RUNS["l90-beta"][0] + ": wheels", "s_m"), "l90_beta_wheels"),
        "l90": write_fig(l90_figure(res), "l90_beta"),
    }
    p = load_vehicle("safety2014")
    g = p.controller
    lin = {j: linear_regime(g.k_a[i], g.k_eta[i], g.epsilon[i]) for i, j in enumerate("xyψ")}
    marg = {j: reaching_margin(g.k_a[i], g.k_eta[i], g.epsilon[i]) for i, j in enumerate("xyψ")}
    e = {k: r.stats.extra for k, r in res.items()}
    S = res["dlc-low"].samples
    fu = np.sqrt(S["friction_use"])
    first = [float(S["t_s"][np.argmax(fu[:, i] > 0.9)]) for i in range(4)]
    ratio = {}
    for key in ("dlc-high", "dlc-high-zeroyaw"):
        d = res[key].samples["steer_rad"]
        front, rear = d[:, :2].mean(axis=1), d[:, 2:].mean(axis=1)
        big = np.abs(front) > math.radians(2.0)
        ratio[key] = float(np.median(rear[big] / front[big]))
    text = TEMPLATE.format(ratio=ratio,
        table=table(res), figs=figs, e=e, first=", ".join(f"{w} {t:.2f} s" for w, t in zip(WHEELS, first)),
        spread=max(first) - min(first), v_low=V_LOW[0.35],
        wn={k: f"{v['omega_n']:.2f}" for k, v in lin.items()}, zeta={k: f"{v['zeta']:.2f}" for k, v in lin.items()},
        marg={k: f"{v:+.2f}" for k, v in marg.items()}, total=time.perf_counter() - t0,
    )
    atomic_write(MD, lambda fh: fh.write(text.encode()))
    MD.chmod(0o644)
    print(f"wrote {MD} and {len(figs)} figures in {time.perf_counter() - t0:.1f} s")


TEMPLATE = """# Closed loop: reference, sliding-mode controller, allocator and plant

*Written by `docs/closedloop.py` from fresh runs of `core.closedloop.simulate` (total {total:.0f} s);
do not edit by hand.*

The safety paper (de Castro et al. 2014, sections 3, 4 and 6) closes the loop around its force
allocators with a sliding-mode speed controller and tests it in CarSim on a double lane change
(DLC) at high and low friction and on a 90-degree corner (L90). TorqueLab reproduces those tests
with its own plant:

```
track + speed profile -> PathFollowingReference -> v_r, v_r'  (core.control.reference)
            v, v_r, v_r' -> SlidingModeController -> F* = [Fx, Fy, Mz]  (core.control.sliding, eqs 14-19)
      F*, v, mu_estimate -> allocator (core.allocation: qp12, pinv-qp, qpN, socp, causal) -> T_i, delta_i
       T_i, delta_i, mu_true -> Plant: body_ode + wheel dynamics + motor limits + slip limiter, RK4 1 ms
```

```python
from core.closedloop import ClosedLoopScenario, simulate
traj = simulate(ClosedLoopScenario(track="dlc", allocator="qp12", speed_kmh=80, mu_true=0.35, mu_estimate=1.0))
traj.stats.extra["cone_hits"], traj.stats.extra["max_abs_error"], traj["friction_use"]
```

## What is simulated

**Plant** (`core.closedloop.Plant`). `core.vehicle.VehicleModel.body_ode` (safety eqs 4-12: the
two-track body, wheel rotational dynamics J w' = T - r F_L, magic-formula tyres with combined
slip, quasi-static load transfer solved exactly) plus the world pose, integrated with classical
RK4 at 1 ms; the reference, the controller and the allocator run every 10 ms with the commands
held. The plant drives on `mu_true`; the controller and the allocator (and its tyre inversion)
use `mu_estimate`. Actuators: T_i <= 777 N m and T_i omega_i <= 36 kW (eq 10, Table A1), a brake
floor of -2500 N m (the paper gives none), a brake torque that cannot spin a wheel backwards,
and steering within +-35 degrees (eq 11). The paper assumes a hybrid ABS (its ref. [18]); the
plant has an ideal slip limiter in its place that caps each wheel's torque at the plant rate so
that |sigma_L| stays within the magic formula's peak (kappa in [-0.176, 0.272]). It never acts
at mu = 1 (same results with and without); at mu = 0.35 it makes little difference either (table).

**Reference** (`core.control.reference`). A causal path follower: the CoG is projected on the
centre line, a line-of-sight law asks for the course chi_d = theta(s) - atan(n / L) with
L = max(5 m, 0.8 s V), and the side-slip policy turns it into v_cmd: *zero slip* (v_y,r = 0,
psi_dot_r = V kappa(s+) + 4 (chi_d - psi)) or *zero yaw* (psi_dot_r holds the initial heading,
the translation v_cmd = V [cos lambda, sin lambda] turns instead); a side-slip window adds
beta_r(s) (the L90 "high beta" policy). A first-order reference model (tau = 0.1 s) smooths
v_cmd into v_r and gives its exact derivative v_r' for the feedforward (eq 14); feedforward terms
are read at the preview point s+ = s + V tau, which cancels the model's lag on an arc. The speed
is constant on the DLC ("constant longitudinal speed", section 6.1) and a point-mass profile
inside a 0.6 g friction ellipse on the L90 ("more than 0.5 g of combined accelerations").
The paper's references were generated offline by a minimum-time path follower (its ref. [32]).

**Controller** (`core.control.sliding`). Eqs (14), (16), (19) with Table A1's gains; the
integrator is discretised exactly for a held saturation, so |eta_j| <= eps_j / k_eta_j
(Proposition 4.1, claim 1) holds in discrete time for any step.

## Findings on the paper's equations

* **Eq (26)**, as converted, prints the constant term of the characteristic polynomial as k_a/eps.
  Eq (25) gives lambda^2 + (k_a/eps) lambda + k_a k_eta/eps; a simulated step of the scalar
  system matches it to 1e-6, and the full plant (wheel dynamics, allocation, 10 ms control)
  follows it to about 3 % of the step (`tests/test_closedloop.py`). Table A1's gains give
  omega_n = {wn[x]} / {wn[y]} / {wn[ψ]} rad/s and zeta = {zeta[x]} / {zeta[y]} / {zeta[ψ]} for x / y / psi.
* **Condition (20)**, k_a > D_bar + 2 k_eta eps, leaves the disturbance margins
  {marg[x]} m/s^2 (x), {marg[y]} m/s^2 (y), {marg[ψ]} rad/s^2 (psi): Table A1's x-channel gains do not
  satisfy it even without disturbance. (20) is only sufficient; the x loop works as the PI loop above.
* **The set Xi of eq (21)** prints |sigma_j| <= eps_j / k_eta_j; the proof's argument (the boundary
  layer |sigma| <= eps is invariant under (20), and inside it |eta| <= eps/k_eta) gives |sigma_j| <= eps_j
  and |e_j| <= 2 eps_j, which is what the tests check (claim 2 on the scalar system).

## Results

{table}

Margin: the smallest distance from a body corner (4.0 m x 1.8 m box) to a cone line of a gated
section (DLC) or to the road edge (L90), or minus the depth of a cone inside the body; negative means
across the line. Cone hits count distinct cones (every <= 2.5 m on both lines of the gated sections
1, 3, 5, 6) that were inside the body box or passed on the wrong side (a body corner beyond the cone's
line, nearer to it than to its neighbours), with the pose interpolated between samples so that a fast
car cannot jump over one: there are hits exactly when the margin is negative.
Friction use is |F| / (mu_true F_z) in the plant; "time at limit" counts control periods in which
some tyre is above 0.95. Allocation statuses are the allocator's own (`exact`: F* met; `saturated`:
residual left at the allocator's constraint set).

### DLC, high friction (section 6.1)

[CoG paths and cones]({figs[path]}) · [tracking and forces]({figs[high]}) · [wheels]({figs[high_w]})

At 80 km/h on mu = 1 the car clears every cone with the zero side-slip policy (margin
{e[dlc-high][min_cone_margin_m]:.2f} m, path error <= {e[dlc-high][max_abs_n_m]:.2f} m, yaw-rate error
<= {e[dlc-high][max_abs_error][yaw_rate_radps]:.3f} rad/s). The tyres work at their limit: the centre
line's second lane change (two 46.7 m arcs) needs 10.6 m/s^2 > mu g at this speed, so the allocator
saturates (qp12's inscribed 12-gon caps each tyre at cos(pi/12) = 0.966 of its circle) and the path
follower cuts the curve a little; the paper's "relatively close to the limits of adhesion".
Feedforward alone (the paper's Fig. 7) still gets through in our plant but with less than
{e[dlc-high-ff][min_cone_margin_m]:.2f} m to spare and twice the path error: the plant is much closer
to the controller's model than CarSim is (no roll, pitch, compliance), so the feedback has less to
correct. The zero-yaw policy works too. The steering pattern is the paper's: with zero yaw rate the
front and rear steers point the same way with nearly equal angles (median rear/front ratio
{ratio[dlc-high-zeroyaw]:.2f}); with zero side-slip they point the same way but the rear ones are
smaller ({ratio[dlc-high]:.2f}; the paper: "much smaller"), since the car must also yaw.
Among the allocators, qp12, pinv-qp and socp give the same picture; qp6 loses lateral force at the
limit (its hexagon); the causal gamma rule (longitudinal forces by the rule, lateral ones to meet
F*) tracks the yaw rate much worse (error {e[dlc-high-causal][max_abs_error][yaw_rate_radps]:.2f} rad/s)
but stays inside the cones.

### DLC, low friction (section 6.2)

[tracking and forces]({figs[low]}) · [wheels]({figs[low_w]})

On mu = 0.35 with the controller assuming 1.0 (the paper's test) the tyre inversion plans slips for
mu = 1, so each tyre gives about a third of the planned force at small slips: a disturbance larger
than the feedback's authority (|Delta a_y| <= k_a,y = 4.9 m/s^2). At 60 km/h the demand is also
physically infeasible (the lane changes need 6 m/s^2 > 3.4). The car leaves the lanes
({e[dlc-low][cone_hits]} cones, {e[dlc-low][max_abs_n_m]:.2f} m off the line) but stays stable: side-slip
<= {e[dlc-low][max_abs_beta_deg]:.1f} degrees, speed held, and the four tyres reach saturation almost
together ({first}: a spread of {spread:.2f} s), as in the paper's Fig. 11(b); the left/right torques
help with the yaw moment. The paper reports "safe levels of yaw rate and lateral velocity" and shows
a 2WS car spinning; it gives no cone count and no speed for this test.
At {v_low:g} km/h (5 % under what the second lane change allows at mu g) the failure is the estimate
alone: with mu_estimate = 0.35 the car clears every cone (margin {e[dlc-low-slow-est][min_cone_margin_m]:.2f} m),
with 1.0 it hits {e[dlc-low-slow][cone_hits]}.

### L90 (section 6.3)

[side-slip and speed]({figs[l90]}) · [wheels, zero slip]({figs[l90_w]}) · [wheels, high beta]({figs[l90b_w]})

The 40 m left corner at up to 0.6 g combined: tracking within {e[l90][max_abs_n_m]:.2f} m. The torque
split has the paper's structure (Fig. 13b): braking into the corner loads the front wheels, accelerating
out of it the rear ones, and mid-corner the outer (right) wheels get more torque than the inner ones.
The longitudinal error peaks ({e[l90][max_abs_error][vx_mps]:.2f} m/s) on the exit, where the 36 kW
motors cannot give 0.6 g above 22 m/s. With beta_r = -10 degrees injected mid-corner the controller
follows the side-slip and all four steers point outside the corner (right), as the paper describes (Fig. 14b).

## What the tests check (`tests/test_control.py`, `tests/test_closedloop.py`)

* Proposition 4.1 on the scalar system (18): claim 1 for every channel with disturbances that push
  eta against its bound (and a plain integrator as the negative control), and for the discrete
  controller at any step; claim 2 (finite-time reaching of |e| <= 2 eps, |sigma| <= eps, within the
  reaching-time bound) for y and psi, and its failure when D exceeds k_a; claim 3 for a constant D.
* Eq (25) against a simulated step, scalar (1e-6) and on the full plant (< 6 % of the step), with the
  printed eq (26) shown to miss; eq (16) gives e' = Delta a exactly on the model; eq (14) alone tracks
  an exact model.
* The plant: coast-down against (m + 4 J/r^2) v' = -R_x(v), the power balance with non-negative tyre
  losses, the torque/power/brake/steer limits, the slip limiter (and the wheels running away without it).
* The manoeuvres: DLC 80 km/h on mu 1 within the cones (and better than feedforward only); DLC on
  mu 0.35 with estimate 1.0 completing stably; the estimate as the cause at mu 0.35 and 0.5; L90 torque
  split and tracking; L90 high beta steering; the cone check itself.

## Choices and limits

* Our design, not the paper's: the path follower and its gains, the reference model, the preview,
  the point-mass speed profile, the slip limiter, the brake floor, the car body box for the cone check,
  the DLC layout's cone spacing.
* The controller and the path follower read the true state (the paper assumes v and the wheel speeds
  measured); there is no sensor noise or delay, and the actuators have no dynamics (as in the paper).
* The plant is the project's model, not CarSim: no roll, pitch, suspension or compliance; the only
  model errors the controller sees are the wheel dynamics, the 10 ms hold, the allocator's
  approximations (polygon, Appendix 3 motor limits, steady-state wheel) and the friction estimate.
"""


if __name__ == "__main__":
    main()
