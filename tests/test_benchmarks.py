"""The benchmark script runs end to end and prints every row of its table (numbers are not checked
here: short runs say nothing about the targets; docs/performance.md holds the measured ones)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
ROWS = ["NumPy / cosim (full log)", "master (no log) / ecos", "default log / no log",
        "floor: zstd of the log / no log", "floor: JSON digits / no log", "floor: best log / no log",
        "floor: best NumPy / cosim", "floor: binary instance channels / no log", "floor: the same with lz4 / no log",
        "validate 2 s log: peak RSS", "plot 2 s log: time", "start-up to first tick"]


@pytest.mark.slow
def test_bench_ratios_quick_prints_every_row():
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_ratios.py"), "--quick"],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    table = r.stdout[r.stdout.index("ratio / measure"):]
    for row in ROWS:
        assert any(line.startswith(row) for line in table.splitlines()), row


def test_bench_image_runs_both_encoders_on_the_same_frames_and_prints_every_row(fmu_dir):
    """bench_image.py checks the two encoders' bytes agree on its frames before it times them."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "SCARA_COSIM_FMU_DIR": str(fmu_dir)}
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_image.py"), "--frames", "30", "--repeat", "1",
                        "--runs", "1", "--stop", "0.2"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = [line.split()[0] for line in r.stdout.splitlines() if line.startswith("  ")]
    assert lines == ["numpy", "c", "empty", "deflate", "rle", "stored", "numpy", "no", "c", "numpy", "run"]
    assert "numpy / c: x" in r.stdout and "run numpy / run c: x" in r.stdout


@pytest.mark.slow
def test_bench_tools_memory_quick_prints_both_tools_on_both_logs():
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_tools_memory.py"), "--quick"],
                       capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = [line.split() for line in r.stdout.splitlines() if line.startswith(("validate ", "plot "))]
    assert [(row[0], row[1], row[2]) for row in rows] == [
        ("validate", "positioning-dynamic", "2"), ("validate", "tracking-compensated", "20"),
        ("plot", "positioning-dynamic", "2"), ("plot", "tracking-compensated", "20")]
    for row in rows:     # wall s, CPU s, peak MB: numbers, the peak that of a Python process at least
        wall, cpu, peak = (float(v) for v in row[4:7])
        assert wall > 0 and cpu > 0 and 30 < peak < 2000, row
