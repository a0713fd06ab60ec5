"""``piezoarm demo``: the main job. For each configuration (default: the printed testbed and its
realistic-moduli variant) an uncontrolled and a controlled lockstep run of the ROS stack
(plant, controller, recorder as three processes, :func:`~piezoarm_ros.launch.sim.run_sim`), both
recorded; then the summary table with the controlled/uncontrolled ratios and the voltages, the
paper's Figures 4 and 5 from the bags, and a check that the recorded tip states are the core's
own sampled closed loop.

Output: ``OUT/<config name>/{uncontrolled,controlled}`` (bags), ``response.png``,
``report.json``, ``nodes.log``. A directory the demo made before (it holds the marker file
``.piezoarm-demo``) is replaced; any other existing directory is refused.
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from ..core.config import load_config
from ..core.lqr import design_lqr
from ..core.model import build_model
from ..core.simulate import simulate_sampled
from ..errors import ConfigError
from ..analysis.plots import plot_response
from ..analysis.report import build_report, report_text
from ..analysis.runs import load_run
from ..launch.sim import run_sim

MARKER = ".piezoarm-demo"
DEFAULT_CONFIGS = ("config/testbed.yaml", "config/testbed_realistic.yaml")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the main job: uncontrolled and controlled lockstep runs of the ROS stack, "
                                    "recorded, with the summary, the figure and the core cross-check")
    p.add_argument("--config", nargs="+", default=list(DEFAULT_CONFIGS), help="model YAML files (default: %(default)s)")
    p.add_argument("--duration", type=float, help="simulated time per run in s (default: the configuration's)")
    p.add_argument("--out", default="runs/demo", help="output directory (default: %(default)s)")
    p.set_defaults(func=cmd_demo)


def _fresh_dir(path: Path) -> None:
    if path.exists():
        if not (path / MARKER).exists():
            raise ConfigError(f"--out: {path} exists and was not made by piezoarm demo (choose another --out)")
        shutil.rmtree(path)
    path.mkdir(parents=True)
    (path / MARKER).write_text("made by piezoarm demo; replaced by the next run\n")


def demo_one(config: str, out: Path, duration: float | None) -> dict:
    """Both runs of one configuration; returns the report (as ``piezoarm report --json``)."""
    cfg = load_config(config)
    model = build_model(cfg)
    design = design_lqr(model)
    _fresh_dir(out)
    with open(out / "nodes.log", "w") as log:
        run_sim(config, out / "uncontrolled", duration_s=duration, control=False, log=log)
        ctl = run_sim(config, out / "controlled", duration_s=duration, control=True,
                      baseline=out / "uncontrolled", log=log)
    runs = [load_run(out / name, cfg, warn=None) for name in ("uncontrolled", "controlled")]
    report = build_report(runs, None, None, runs[0], config)
    (out / "report.json").write_text(json.dumps(report, indent=2))
    plot_response(runs, str(out / "response.png"), title=f"End-effector vibration, {Path(config).name}")
    core = simulate_sampled(model, design, duration=runs[1].t[-1])
    n = min(len(core.tip), len(runs[1].tip))
    err = np.max(np.abs(runs[1].tip[:n] - core.tip[:n])) / np.max(np.abs(core.tip[:n]))
    f = model.modes.frequencies_hz
    c = cfg.controller
    print(f"== {config}: first modes {', '.join(f'{x:.4g}' for x in f[:4])} Hz; c_p = "
          f"{model.arm.composite.c_p:.3e} N m/V")
    print(f"   LQR {c.order}/{c.design}, weights {c.weights} (R {design.input_weights}, modes {c.modes}), "
          f"limit {design.voltage_limit:g} V; {len(runs[1].t)} steps recorded per topic; ROS run "
          f"{ctl.wall_s:.1f} s wall")
    print(report_text(report, runs, [(0.0, float("inf"))]).split("\n\n", 1)[1])
    print(f"   recorded tip states vs the core's own sampled closed loop: {err:.1e} relative (max)")
    print(f"   bags: {out}/uncontrolled, {out}/controlled; figure: {out}/response.png\n")
    return report


def cmd_demo(args: argparse.Namespace) -> int:
    out = Path(args.out)
    for config in args.config:
        demo_one(config, out / Path(config).stem, args.duration)
    return 0
