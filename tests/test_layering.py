"""core/ is physics and solvers only: importing every core module pulls in no UI package (docs/TEAM.md)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN = ("app", "viser", "plotly", "rerun")


def _core_modules() -> list[str]:
    names = []
    for path in sorted((ROOT / "core").rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names.append(".".join(parts))
    return names


def test_core_modules_are_found():
    mods = _core_modules()
    # the walk really sees the packages the architecture describes
    for name in ("core", "core.vehicle", "core.track", "core.mintime.ocp", "core.allocation.qp", "core.closedloop"):
        assert name in mods


def test_core_never_imports_app_or_ui_packages():
    code = (
        "import importlib, json, sys\n"
        f"for name in {_core_modules()!r}:\n"
        "    importlib.import_module(name)\n"
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r})\n"
        "print(json.dumps(bad))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout.strip().splitlines()[-1]) == []


def test_the_check_can_fail():
    """The same probe sees a UI package once something imports it (so the test above can fail)."""
    code = (
        "import json, sys\n"
        "import core.track, plotly\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r})))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert "plotly" in json.loads(res.stdout.strip().splitlines()[-1])


def _imported_core_modules(names: list[str]) -> list[str]:
    code = (
        "import importlib, json, sys\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] == 'core')))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_no_cycle_between_allocation_and_mintime():
    """The gamma rule (core.causal) belongs to neither package; the allocators never load the OCP."""
    allocation = [m for m in _core_modules() if m == "core.allocation" or m.startswith("core.allocation.")]
    loaded = _imported_core_modules(allocation)
    assert "core.causal" in loaded  # the online causal allocator uses the rule
    assert not [m for m in loaded if m.startswith(("core.mintime", "core.study"))]
    rule = _imported_core_modules(["core.causal"])
    assert not [m for m in rule if m.startswith(("core.mintime", "core.allocation", "core.study"))]
    # the study is where both meet
    assert {"core.mintime", "core.allocation"} <= set(_imported_core_modules(["core.study.allocation_norisring"]))
