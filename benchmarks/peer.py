"""A peer simulator beside oavc: PyFlyt (PyBullet) with 10 quadrotors hovering, real-time factor.

PyFlyt is not a project dependency: this script runs it in a throw-away virtual environment
(``--venv``, default ``$OAVC_PEER_VENV`` or ``<tmp>/oavc-peer-venv``), created on first use with
``python3 -m venv`` and ``pip install PyFlyt==0.29.0`` (PyBullet comes with it). Ten "quadx" drones
(PyFlyt's Crazyflie-class default, its cascaded PID flight controller, mode 7: position setpoint)
hold their start positions, 1 m apart at 1 m altitude, physics at PyFlyt's 240 Hz; no rendering.
The figure is simulated seconds per wall second of ``Aviary.step`` over ``--duration`` s,
the median of ``--repeats``, also with ``time.process_time``.

Run: ``.venv/bin/python benchmarks/peer.py [--duration 20] [--repeats 3]``. Prints one line
``peer PyFlyt 10 drones hovering real-time factor X (cpu Y)`` (``benchmarks/report.py`` reads it).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

PYFLYT = "PyFlyt==0.29.0"

# Runs inside the peer venv (no oavc there): prints "<wall rtf> <cpu rtf>" per repeat.
CHILD = r"""
import statistics, sys, time
import numpy as np
from PyFlyt.core import Aviary

duration, repeats, n = float(sys.argv[1]), int(sys.argv[2]), 10
start = np.array([[i % 5, i // 5, 1.0] for i in range(n)], dtype=float)
walls, cpus = [], []
for _ in range(repeats):
    env = Aviary(start_pos=start, start_orn=np.zeros((n, 3)), render=False, drone_type="quadx")
    env.set_mode(7)  # position setpoints (x, y, yaw, z): hover where they are
    env.set_all_setpoints(np.column_stack([start[:, :2], np.zeros(n), start[:, 2]]))
    steps = int(round(duration / env.step_period))
    w, c = time.perf_counter(), time.process_time()
    for _ in range(steps):
        env.step()
    w, c = time.perf_counter() - w, time.process_time() - c
    simulated = steps * env.step_period
    drift = float(np.abs(np.array(env.all_states)[:, 3, :] - start).max())
    env.disconnect()
    walls.append(simulated / w)
    cpus.append(simulated / c)
print(statistics.median(walls), statistics.median(cpus), drift)
"""


def peer_python(venv: Path) -> Path:
    """The peer venv's python, creating the venv with PyFlyt on first use."""
    python = venv / "bin" / "python"
    probe = [str(python), "-c", "import PyFlyt.core"]
    if python.exists() and subprocess.run(probe, capture_output=True).returncode == 0:
        return python
    print(f"creating the peer venv {venv} ({PYFLYT}) ...", file=sys.stderr)
    subprocess.run(["python3", "-m", "venv", str(venv)], check=True)
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", PYFLYT], check=True)
    return python


def measure(duration: float, repeats: int, venv: Path) -> tuple[float, float, float]:
    """(wall, cpu) real-time factors of PyFlyt hovering 10 drones, and their largest drift, m."""
    python = peer_python(venv)
    out = subprocess.run(
        [str(python), "-c", CHILD, str(duration), str(repeats)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    wall, cpu, drift = (float(v) for v in out[-3:])
    return wall, cpu, drift


def default_venv() -> Path:
    return Path(os.environ.get("OAVC_PEER_VENV", Path(tempfile.gettempdir()) / "oavc-peer-venv"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--venv", type=Path, default=default_venv())
    args = parser.parse_args()
    wall, cpu, drift = measure(args.duration, args.repeats, args.venv)
    print(
        f"peer PyFlyt 10 drones hovering real-time factor {wall:.1f}x (cpu {cpu:.1f}x), "
        f"{args.duration:.0f} s simulated at 240 Hz, largest drift {drift * 100:.1f} cm"
    )


if __name__ == "__main__":
    main()
