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
