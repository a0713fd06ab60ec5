"""Benchmark of the model core (no ROS): closed-loop step rate and model build + LQR time.

Reports, for the testbed with 5 elements per link:
- the core's sampled closed loop (:func:`simulate_sampled`: gain, clip, exact ZOH step,
  recording) in steps/s, next to a bare ``x = Φ @ x`` loop of the same size (the floor);
- model build (assembly, reduction, modes, state space) and LQR design time for 5, 10, 20
  and 50 elements per link (``arm.refine`` 1, 2, 5, 10).

Run: ``.venv/bin/python bench/bench_core.py [--out bench/RESULTS_core.md]``.
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from piezoarm_ros.core.config import load_config, replace
from piezoarm_ros.core.lqr import design_lqr
from piezoarm_ros.core.model import build_model
from piezoarm_ros.core.simulate import simulate_sampled

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def best_of(fn, repeats: int = 5) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def machine() -> str:
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return (f"{platform.node()}: {os.cpu_count()} cores, {cpu}; Python {platform.python_version()}, "
            f"numpy {np.__version__}; OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '-')}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--out", help="also write the results as Markdown to this file")
    args = ap.parse_args()
    cfg = load_config(os.path.join(ROOT, "config", "testbed.yaml"))
    model = build_model(cfg)
    design = design_lqr(model)
    dt = cfg.simulation.dt_s
    n_steps = args.steps
    phi = model.discrete(dt).Phi
    x0 = model.arm.initial_state()

    def bare() -> None:
        x = x0
        for _ in range(n_steps):
            x = phi @ x

    t_bare = best_of(bare)
    t_core = best_of(lambda: simulate_sampled(model, design, duration=n_steps * dt))
    unlimited = replace(cfg, **{"controller.voltage_limit_v": 1e12})
    design_free = design_lqr(model, unlimited.controller)
    t_linear = best_of(lambda: simulate_sampled(model, design_free, duration=n_steps * dt))
    saturated = float(np.mean(np.abs(simulate_sampled(model, design, duration=n_steps * dt).U) >= design.voltage_limit))
    t_free = best_of(lambda: simulate_sampled(model, None, duration=n_steps * dt))
    lines = [
        "# Core benchmark", "", f"Machine: {machine()}", "",
        f"Closed loop, testbed (5 elements per link, {model.n_states} states, {model.n_patches} patches), "
        f"{n_steps} steps, best of 5:", "",
        "| loop | steps/s | µs/step | vs bare |", "|---|---|---|---|",
    ]
    for name, t in (("bare `x = Φ @ x`", t_bare),
                    (f"core sampled closed loop, default testbed (±1 kV; {100 * saturated:.0f} % of the commands clipped)",
                     t_core),
                    ("core sampled closed loop, no voltage limit (nothing clipped)", t_linear),
                    ("core uncontrolled (step, record)", t_free)):
        lines.append(f"| {name} | {n_steps / t:,.0f} | {1e6 * t / n_steps:.2f} | {t / t_bare:.2f}x |")
    lines += ["", "Model build and LQR design (configured controller), best of 3:", "",
              "| elements per link | states | build [ms] | LQR design [ms] |", "|---|---|---|---|"]
    for refine in (1, 2, 4, 10):
        c = replace(cfg, **{"arm.refine": refine})
        t_build = best_of(lambda: build_model(c), 3)
        m = build_model(c)
        t_lqr = best_of(lambda: design_lqr(m), 3)
        lines.append(f"| {5 * refine} | {m.n_states} | {1e3 * t_build:.1f} | {1e3 * t_lqr:.1f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)


if __name__ == "__main__":
    main()
