"""`piezoarm demo` (the README's main command) on a short run: bags, figure, report, cross-check."""
import json
import re
import subprocess
import sys
from pathlib import Path

from piezoarm_ros.bag import BagReader

ROOT = Path(__file__).resolve().parents[1]


def test_demo_records_both_runs_and_reports(tmp_path):
    out = tmp_path / "demo"
    r = _demo(out, "0.5")
    assert r.returncode == 0, r.stderr[-2000:]
    run = out / "testbed"
    for name in ("uncontrolled", "controlled"):
        with BagReader(run / name) as reader:
            assert reader.topics["/piezoarm/tip_state"].message_count == 501
    report = json.loads((run / "report.json").read_text())
    assert [e["controlled"] for e in report["runs"]] == [False, True]
    assert (run / "response.png").stat().st_size > 20_000
    assert "ratio controlled" in r.stdout and "peak / RMS voltage [V]" in r.stdout
    err = float(re.search(r"core's own sampled closed loop: ([0-9.e+-]+) relative", r.stdout).group(1))
    assert err < 1e-9
    # a second run replaces the demo's own output ...
    assert _demo(out, "0.2").returncode == 0
    with BagReader(run / "controlled") as reader:
        assert reader.topics["/piezoarm/tip_state"].message_count == 201
    # ... and refuses a directory it did not make, leaving it alone
    foreign = tmp_path / "foreign"
    (foreign / "testbed").mkdir(parents=True)
    (foreign / "testbed" / "keep.txt").write_text("mine")
    r3 = _demo(foreign, "0.2")
    assert r3.returncode == 2 and "was not made by piezoarm demo" in r3.stderr
    assert (foreign / "testbed" / "keep.txt").read_text() == "mine"


def _demo(out, duration):
    return subprocess.run([sys.executable, "-m", "piezoarm_ros.cli", "demo", "--config", "config/testbed.yaml",
                           "--duration", duration, "--out", str(out)], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)
