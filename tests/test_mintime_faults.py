"""Motor faults in the minimum-time OCP (core.mintime Scenario.faults, torquelab solve --fault)."""
from __future__ import annotations

import pytest

from app.cli import main
from core.mintime import MinTimeError, Scenario, solve


def test_fault_scenarios_are_validated():
    sc = Scenario(track="hairpin", limits="motors", faults=("RL:lost",))
    assert sc.faults == ("rl:lost",) and sc.wheel_drive_scale == (1.0, 1.0, 0.0, 1.0)
    assert "rl:lost" in sc.label() and sc.to_dict()["faults"] == ["rl:lost"]
    assert "faults" not in Scenario(track="hairpin").to_dict()        # healthy runs keep their cache keys
    assert Scenario(track="hairpin", limits="motors", faults=("fr:derated:0.5",)).wheel_drive_scale[1] == 0.5
    for kw, word in [({"faults": ("rl:lost",)}, "limits motors"),
                     ({"faults": ("rl:lost",), "limits": "motors", "allocation": "causal"}, "causal"),
                     ({"faults": ("rl:stuck:100",), "limits": "motors"}, "closed-loop"),
                     ({"faults": ("rl:lost@1",), "limits": "motors"}, "whole run"),
                     ({"faults": ("rl:derated:2",), "limits": "motors"}, r"\[0, 1\]"),
                     ({"faults": ("rl:lost",), "limits": "motors", "powertrain": "axle-diff"}, "axle")]:
        with pytest.raises(MinTimeError, match=word):
            Scenario(track="hairpin", **kw)


@pytest.mark.parametrize("argv", [["--fault", "xx:lost"], ["--fault", "rl:stuck:10"], ["--fault", "rl:lost"],
                                  ["--fault", "rl:lost", "--limits", "motors", "--allocation", "causal"]])
def test_cli_fault_usage_errors_exit_2(argv, capsys):
    assert main(["solve", "--track", "hairpin", *argv, "--json"]) == 2
    assert "fault" in capsys.readouterr().err


@pytest.mark.slow
def test_a_lost_rear_motor_costs_time_and_gives_no_drive():
    base = dict(track="hairpin", limits="motors", ds_m=5.0)
    healthy = solve(Scenario(**base), cache=False)
    lost = solve(Scenario(**base, faults=("rl:lost",)), cache=False)
    same = solve(Scenario(**base, faults=("rl:derated:1",)), cache=False)
    for t in (healthy, lost, same):
        assert t.stats.status in ("solved", "acceptable")
    assert lost.duration_s > healthy.duration_s + 1e-3
    assert lost["torque_nm"][:, 2].max() <= 1e-3                # the rear-left wheel only brakes
    assert healthy["torque_nm"][:, 2].max() > 100.0
    assert same.duration_s == pytest.approx(healthy.duration_s, rel=1e-6)


@pytest.mark.slow
def test_faults_with_the_energy_model():
    """A lost motor with the energy model gives neither drive nor regeneration and draws nothing (its
    inverter is off, core.energy.motor_connected); a derated one stays within F of its torque and
    regeneration limits; the energy balance still closes; a budget is met with the fault."""
    import numpy as np

    from core.energy import EnergyParams

    en = EnergyParams()
    base = dict(track="hairpin", limits="motors", ds_m=5.0, energy=True)
    healthy = solve(Scenario(**base), cache=False)
    lost = solve(Scenario(**base, faults=("rl:lost",)), cache=False)
    half = solve(Scenario(**base, faults=("rr:derated:0.5",)), cache=False)
    for t in (healthy, lost, half):
        assert t.stats.status in ("solved", "acceptable")
        s, x = t.samples, t.stats.extra
        net = (s["traction_energy_j"][-1] - s["regen_energy_j"][-1] + s["loss_energy_j"][-1]).sum()
        assert s["battery_energy_j"][-1] == pytest.approx(net, rel=1e-6)
        assert x["energy_kwh"] == pytest.approx(s["battery_energy_j"][-1] / 3.6e6, rel=1e-9)
    s = lost.samples
    assert np.abs(s["motor_torque_nm"][:, 2]).max() < 1e-3
    assert s["regen_energy_j"][-1, 2] < 1.0 and s["loss_energy_j"][-1, 2] == 0.0 and s["traction_energy_j"][-1, 2] < 1.0
    assert healthy.samples["loss_energy_j"][-1, 2] > 1000.0      # the healthy rear-left motor loses energy
    assert lost.duration_s > healthy.duration_s + 1e-3
    tm = half.samples["motor_torque_nm"][:, 3]
    p = lost.vehicle()
    assert tm.max() <= 0.5 * p.motor_torque_max_nm + 1e-3 and tm.min() >= -0.5 * en.regen_torque_max_nm - 1e-3
    assert healthy.samples["motor_torque_nm"][:, 3].max() > 0.6 * p.motor_torque_max_nm
    # a budget with the fault: slower, at most the budget
    e_lost = lost.stats.extra["energy_kwh"]
    tight = solve(Scenario(**{k: v for k, v in base.items() if k != "energy"}, faults=("rl:lost",),
                           energy_kwh=0.8 * e_lost), cache=False)
    assert tight.stats.status in ("solved", "acceptable")
    assert tight.stats.extra["energy_kwh"] <= 0.8 * e_lost * (1 + 1e-6) and tight.duration_s > lost.duration_s
    assert np.abs(tight.samples["motor_torque_nm"][:, 2]).max() < 1e-3


@pytest.mark.slow
def test_a_faulty_optimum_is_driven_by_the_same_faulty_car(tmp_path, capsys):
    """'Drive this run' / `simulate --follow` of a run solved with `rl:lost` drove a healthy car along
    it (the closed loop took no fault from the run). The run's faults now act from t = 0, known to the
    allocator at once; --fault adds to them; the causal allocator is refused for such a run."""
    import json

    import numpy as np

    from core.closedloop import follow_scenario, simulate
    from core.control.follow import scenario_defaults

    lost = solve(Scenario(track="hairpin", limits="motors", ds_m=5.0, faults=("rl:lost",)), cache=False)
    path = tmp_path / "lost.npz"
    lost.save(path)
    base = scenario_defaults(lost)
    assert base["faults"] == ("rl:lost@0",) and base["fault_detect_s"] == 0.0
    assert "faults" not in scenario_defaults(solve(Scenario(track="hairpin", limits="motors", ds_m=5.0)))
    sc = follow_scenario(str(path), 0.9)
    assert sc.faults == ("rl:lost@0",) and sc.fault_detect_s == 0.0 and "rl:lost@0" in sc.label()
    tr = simulate(sc)
    assert tr.samples["torque_nm"][:, 2].max() <= 1e-6            # the rear-left wheel only brakes, from the start
    assert tr.stats.extra["faults"][0]["wheel"] == "rl"
    # the CLI: the same faults, --fault adds one, causal refused
    assert main(["simulate", "--follow", str(path), "--speed-scale", "0.9", "--fault", "fr:derated:0.5@1",
                 "--json"]) in (0, 1)
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [f["wheel"] for f in out["faults"]] == ["rl", "fr"] and out["faults"][0]["detect_s"] == 0.0
    assert main(["simulate", "--follow", str(path), "--allocator", "causal", "--json"]) == 2
    assert "solved with fault rl:lost@0" in capsys.readouterr().err
    assert np.isfinite(out["manoeuvre_time_s"])
