"""The launcher's signal that the plant's run has started is the plant's ready file, not its log."""
from __future__ import annotations

import os
import sys
from pathlib import Path

from conftest import REPO

from piezoarm_ros.launch.process import NodeProcess
from piezoarm_ros.nodes import PLANT_RUNNING, READY_FILE_ENV


def _run(code: str, ready: Path) -> NodeProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop(READY_FILE_ENV, None)
    proc = NodeProcess("plant", [sys.executable, "-c", code], env, None, ready_file=ready)
    assert proc.proc.wait(timeout=60) == 0
    return proc


def test_ready_once_the_plant_announces_it(tmp_path: Path) -> None:
    ready = tmp_path / "plant.ready"
    ready.write_text("left over from an earlier run\n")
    proc = _run("import os\nassert not os.path.exists(os.environ['PIEZOARM_READY_FILE'])\n"
                "from piezoarm_ros.nodes import announce_ready\nannounce_ready()\n", ready)
    assert proc.ready()
    assert ready.read_text().strip().isdigit()  # the plant's pid, written whole


def test_a_log_line_is_not_the_signal(tmp_path: Path) -> None:
    proc = _run(f"print({PLANT_RUNNING!r}, flush=True)\n", tmp_path / "plant.ready")
    proc._reader.join(timeout=10)
    assert PLANT_RUNNING in proc.tail
    assert not proc.ready()
