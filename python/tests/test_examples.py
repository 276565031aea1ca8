"""The examples run end to end (the torch one with its numpy stand-in)."""

import os
import subprocess
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def test_uail_example_first_round_runs(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            os.path.join(ROOT, "examples", "python", "uail_torch.py"),
            "--backend", "numpy", "--out", str(tmp_path), "--rounds", "1",
            "--demo-frames", "600", "--frames", "300", "--eval-episodes", "2", "--town", "town2",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    assert "round 1: eta" in out.stdout and "learner alone" in out.stdout
