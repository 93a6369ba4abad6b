"""Every example runs (in its --quick size) and prints what it promises."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.py"))


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs(script, tmp_path):
    res = subprocess.run([sys.executable, str(script), "--quick"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    pngs = [line.split()[-1] for line in res.stdout.splitlines() if line.startswith("wrote")]
    assert pngs and all((tmp_path / p).stat().st_size > 1000 for p in pngs)
