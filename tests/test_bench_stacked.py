"""benchmarks/bench_stacked.py: copies of a network batched beside one by one, and the gradients of both agree."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # a subprocess that builds and times the networks: ~15 s
def test_the_stacked_benchmark_times_both_passes_and_their_gradients_agree():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_stacked.py"), "--copies", "2",
                          "--repeats", "1", "--rows", "24", "--rewards", "cnn"],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    rows = re.findall(r"^\s+2\s+([\d.]+) ms\s+([\d.]+) ms\s+([\d.]+) ms\s+([\d.]+) ms\s+([\d.]+)x\s+(\S+)", out.stdout,
                      re.M)
    assert len(rows) == 3, out.stdout  # the agent's update, the reward on its own rows and on shared rows
    for *times, gain, gap in rows:
        assert all(float(t) > 0 for t in times) and float(gain) > 0
        assert float(gap) < 1e-3, out.stdout
