"""How fast `torquelab` stops on SIGINT / SIGTERM: signal -> cancelled JSON line -> process gone.

    .venv/bin/python benchmarks/signals.py [--only solve,study-pool] [--reps 1]

Each command runs in its own process (its own session, as a service manager would start it) with
``--json``; once it has loaded CasADi (its imports are done) and then ``--settle`` seconds more,
it is sent the signal. Reported per run: the seconds from the signal to the last stdout line
(``{"ok": false, "status": "cancelled", ...}``) and to the process's exit, the exit status, and
the load average. Target (issue 15): gone within about one second. The `study` commands signal
once the first case's row is in the results table (a process-pool study, the Norisring lap still
solving in the other worker).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

STUDY = 'name = "stop"\n[base]\nlimits = "motors"\nds_m = 3.0\n[axes]\ntrack = ["hairpin", "norisring"]\n'

COMMANDS = {
    "solve": (("solve", "--track", "norisring", "--ds", "3", "--no-cache", "--out", "n.npz"), signal.SIGTERM),
    "record": (("record", "--track", "norisring", "--ds", "3", "--no-cache", "-o", "x.rrd"), signal.SIGINT),
    "simulate": (("simulate", "--track", "l90", "--speed-profile", "point-mass", "--allocator", "socp",
                  "--out", "s.npz"), signal.SIGTERM),
    "pareto": (("pareto", "--track", "hairpin", "--ds", "5", "--points", "4"), signal.SIGINT),
    "sensitivity": (("sensitivity", "--track", "norisring", "--ds", "3", "--param", "mu,mass"), signal.SIGTERM),
    "allocation-bench": (("allocation-bench", "--no-cache"), signal.SIGINT),
    "study-pool": (("study", "run", "st.toml", "--workers", "2", "--out", "o"), signal.SIGTERM),
    "study-serial": (("study", "run", "st.toml", "--executor", "serial", "--out", "o"), signal.SIGTERM),
    "study-dask": (("study", "run", "st.toml", "--executor", "dask", "--workers", "2", "--out", "o"), signal.SIGTERM),
}


def _casadi_loaded(pid: int) -> bool:
    try:
        return "casadi" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def measure(name: str, settle_s: float, timeout_s: float = 300.0) -> dict:
    argv, sig = COMMANDS[name]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "st.toml").write_text(STUDY)
        env = {**os.environ, "TORQUELAB_CACHE": str(d / "cache"), "PYTHONUNBUFFERED": "1",
               "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        proc = subprocess.Popen([sys.executable, "-m", "app.cli", *argv, "--json"], cwd=d, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
        lines: list[tuple[float, str]] = []

        def read() -> None:
            for line in proc.stdout:
                lines.append((time.monotonic(), line))

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        end = time.monotonic() + timeout_s
        table = d / "o" / "results.csv"
        while time.monotonic() < end and proc.poll() is None:
            if name.startswith("study"):
                if table.exists() and len(table.read_text().splitlines()) >= 2:
                    break
            elif _casadi_loaded(proc.pid):
                time.sleep(settle_s)
                break
            time.sleep(0.02)
        if proc.poll() is not None:
            return {"command": name, "error": f"finished before the signal (exit {proc.returncode})"}
        t_sig = time.monotonic()
        proc.send_signal(sig)
        try:
            proc.wait(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        t_exit = time.monotonic()
        reader.join(timeout=5)
        last = lines[-1] if lines else (float("nan"), "")
        try:
            doc = json.loads(last[1])
        except json.JSONDecodeError:
            doc = {}
        return {"command": name, "signal": sig.name, "exit": proc.returncode, "json_s": last[0] - t_sig,
                "exit_s": t_exit - t_sig, "status": doc.get("status"), "load": os.getloadavg()[0]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", help="comma-separated commands: " + ", ".join(COMMANDS))
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument("--settle", type=float, default=1.0, help="seconds after CasADi has loaded (default 1)")
    args = ap.parse_args()
    names = args.only.split(",") if args.only else list(COMMANDS)
    print(f"{'command':18s} {'signal':8s} {'exit':>4s} {'-> JSON (s)':>11s} {'-> gone (s)':>11s}  status     load")
    for name in names:
        for _ in range(args.reps):
            r = measure(name, args.settle)
            if "error" in r:
                print(f"{name:18s} {r['error']}")
                continue
            print(f"{name:18s} {r['signal']:8s} {r['exit']:4d} {r['json_s']:11.2f} {r['exit_s']:11.2f}  "
                  f"{r['status'] or '-':10s} {r['load']:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
