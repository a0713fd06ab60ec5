"""The realtime plant's and controller's loop threads under ``SCHED_FIFO`` (``realtime_priority``), read back from
the kernel (``/proc/PID/stat``, ``sched_getscheduler``), and the one warning where the policy
is refused (the process started without ``CAP_SYS_NICE`` by ``setpriv``)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO, TESTBED

from piezoarm_ros.launch.process import launched_nodes

SCHED_FIFO = 1  # the policy field of /proc/PID/stat (sched.h)


def _policy(pid: int) -> tuple[int, int]:
    """``(policy, rt_priority)`` of the thread ``pid`` from the kernel."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[38]), int(fields[37])  # fields 41 and 40 of proc(5); the state (field 3) is index 0


def test_set_fifo_priority_is_what_the_kernel_reports() -> None:
    code = ("import os\nfrom piezoarm_ros.ros.libc import set_fifo_priority\n"
            "assert set_fifo_priority(0) is None and os.sched_getscheduler(0) == os.SCHED_OTHER\n"
            "assert set_fifo_priority(17) is None\n"
            "assert os.sched_getscheduler(0) == os.SCHED_FIFO | os.SCHED_RESET_ON_FORK\n"
            "assert os.sched_getparam(0).sched_priority == 17\n"
            "assert set_fifo_priority(9) is None and os.sched_getparam(0).sched_priority == 17  # never lowered\n"
            "import subprocess, sys\n"  # a process started from the raised thread begins under the normal policy
            "child = 'import os; print(os.sched_getscheduler(0))'\n"
            "assert subprocess.run([sys.executable, '-c', child], capture_output=True, text=True).stdout.strip() == "
            "str(os.SCHED_OTHER)\n"
            "from piezoarm_ros.ros.libc import normal_scheduling\n"
            "normal_scheduling()\n"
            "assert os.sched_getscheduler(0) == os.SCHED_OTHER\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


pytest.importorskip("rclpy")


def test_the_realtime_plant_ticks_under_sched_fifo_and_its_other_threads_do_not(
        piezoarm_background: Any, tmp_path: Path) -> None:
    run = piezoarm_background("sim", "--config", str(TESTBED), "--duration", "3", "--mode", "realtime",
                              "--param", "plant.realtime_priority=33", "--out", str(tmp_path / "rt"))
    run.wait_for("peers matched: running")
    plant = launched_nodes(run.proc.pid)["plant"]
    deadline = time.monotonic() + 5
    while _policy(plant) != (SCHED_FIFO, 33) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _policy(plant) == (SCHED_FIFO, 33)  # the main thread: the loop
    others = [int(t.name) for t in Path(f"/proc/{plant}/task").iterdir() if int(t.name) != plant]
    assert others and all(_policy(t)[0] != SCHED_FIFO for t in others)  # DDS threads keep the normal policy
    controller = launched_nodes(run.proc.pid)["controller"]
    assert _policy(controller) == (SCHED_FIFO, 49)  # the controller's loop, one below the plant by default
    code, _, err = run.finish()
    assert code == 0, err
    assert "realtime_priority" not in err


@pytest.mark.skipif(shutil.which("setpriv") is None or os.geteuid() != 0, reason="needs setpriv, as root")
def test_without_cap_sys_nice_the_plant_warns_once_and_runs(ros_env: dict[str, str], tmp_path: Path) -> None:
    cmd = ["setpriv", "--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice", sys.executable, "-m",
           "piezoarm_ros.cli", "sim", "--config", str(TESTBED), "--duration", "1", "--mode", "realtime",
           "--out", str(tmp_path / "rt")]
    done = subprocess.run(cmd, cwd=REPO, env=ros_env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    warnings = [ln for ln in done.stderr.splitlines() if "realtime_priority" in ln]
    assert len(warnings) == 2, warnings  # one per node, once
    for node, priority in (("plant", 50), ("controller", 49)):
        (line,) = [ln for ln in warnings if ln.startswith(f"[{node}]")]
        assert "WARN" in line and f"SCHED_FIFO priority {priority} refused (Operation not permitted" in line
        assert line.endswith("the loop runs with normal scheduling")
