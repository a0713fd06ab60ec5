"""``piezoarm plot`` and ``piezoarm report``: the paper's Figures 4 and 5, and their numbers, from bags.

Both read recorded runs (:func:`load_run`): the end-effector states on ``<ns>/tip_state`` and
the patch voltages on ``<ns>/piezo_voltages``, each sample placed at the simulation time of its
step tag (``dim[1] = "step=k"``: ``t = k dt``; untagged messages at their index), ``dt`` and the
rest position from the model configuration (``--config``). The recorder does not store which
configuration a run used, so it is an option (default ``config/testbed.yaml``); a bag whose
first tip state is not the configuration's initial one gets a warning. The displacement is the
tip position minus its rest position, the undeformed node 11 of the configured geometry
(:meth:`~piezoarm_ros.core.arm.Arm.tip_output`): the first recorded sample is the deformed
start, not the rest.

``plot`` draws X and Y displacement against time (the paper's Figures 4 and 5), every bag
overlaid, and a panel of the patch voltages of the controlled runs.

``report`` gives, per run and per ``--window T0:T1`` (default: the whole run):

- peak and RMS displacement in X and Y and the peak and RMS voltage, overall and per patch,
  with :func:`~piezoarm_ros.core.simulate.summarize_arrays` (the core's one summary);
- the controlled/uncontrolled ratios of the peaks and RMS values, against the baseline: the
  bag given with ``--baseline``, else the first bag whose voltages are all zero;
- the settling time in X and Y: the first time after which the displacement stays within
  ``±band`` (``--band``, default 2 % of the baseline's largest peak), ``None`` if it has not
  settled by the end of the record;
- the decay rate ``σ`` (1/s) in X and Y, the displacement envelope decaying as ``e^{-σ t}``: the
  peak ``|d|`` of each period of the dominant oscillation (from the spectrum), and the
  least-squares line through their logarithms against time, with its R²; the rate is left out
  (``-``, ``null``) when the record holds fewer than 6 periods of that oscillation, or when
  R² < 0.5: the envelope is then not exponential (an undamped run's beating modes, which a line
  would report as a spurious rate of a few hundredths per second).

Errors (a missing, empty, truncated, corrupt or non-MCAP bag; a bag without the two topics) are
a :class:`~piezoarm_ros.errors.BagError`: one line, exit code 2.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..bag import BagReader
from ..core.config import Config, load_config
from ..core.simulate import Summary, summarize_arrays, summary_table
from ..errors import BagError, ConfigError

TIP_SUFFIX = "/tip_state"
VOLTAGE_SUFFIX = "/piezo_voltages"
ARRAY_TYPE = "std_msgs/msg/Float64MultiArray"
STEP_PREFIX = "step="
DEFAULT_CONFIG = Path("config") / "testbed.yaml"
BAND_FRACTION = 0.02
"""Default settling band: this fraction of the baseline's largest peak displacement."""


# --------------------------------------------------------------------------- reading runs

@dataclass(frozen=True)
class RecordedRun:
    """One recorded run: tip states and voltages on the simulation time axis.

    Attributes
    ----------
    bag
        The bag directory (or file) read.
    name
        The bag's name (its directory).
    t, tip
        Simulation time (s) and tip state ``[x, y, theta, vx, vy, omega]`` (SI, world frame,
        absolute) of every ``tip_state`` message.
    tip_rest
        The undeformed tip state of the configuration.
    t_u, voltages
        Simulation time (s) and patch voltages (V, M x patches) of every ``piezo_voltages``
        message.
    patch_names
        The patches, in the order of the voltages.
    dt
        The configuration's sampling step (s).
    """

    bag: Path
    name: str
    t: np.ndarray
    tip: np.ndarray
    tip_rest: np.ndarray
    t_u: np.ndarray
    voltages: np.ndarray
    patch_names: tuple[str, ...]
    dt: float

    @property
    def displacement(self) -> np.ndarray:
        """Tip displacement from rest, X and Y (m), N x 2."""
        return self.tip[:, :2] - self.tip_rest[:2]

    @property
    def controlled(self) -> bool:
        """Some patch voltage is not zero."""
        return bool(self.voltages.size) and bool(np.any(self.voltages != 0.0))

    @property
    def label(self) -> str:
        """The run's name in tables (the bag's name, cut to the table's column)."""
        return self.name[:21]

    @property
    def legend(self) -> str:
        """The run's name in figures: the bag's name and whether it was controlled."""
        return f"{self.name} ({'controlled' if self.controlled else 'uncontrolled: 0 V'})"


def find_config(path: str | os.PathLike[str] | None) -> Path:
    """The configuration file: ``path``, else ``config/testbed.yaml`` of the working directory,
    of the source tree or of the installed package's share directory."""
    if path is not None:
        return Path(path)
    for candidate in (Path.cwd() / DEFAULT_CONFIG, Path(__file__).resolve().parents[2] / DEFAULT_CONFIG):
        if candidate.is_file():
            return candidate
    try:
        from ament_index_python.packages import get_package_share_directory

        candidate = Path(get_package_share_directory("piezoarm_ros")) / DEFAULT_CONFIG
        if candidate.is_file():
            return candidate
    except (ImportError, LookupError, ValueError, OSError):  # OSError: AMENT_PREFIX_PATH not set
        pass
    raise ConfigError(f"no {DEFAULT_CONFIG} here, in the source tree or the installed package: give --config")


def _topic(reader: BagReader, suffix: str, namespace: str | None) -> str:
    if namespace is not None:
        name = namespace.rstrip("/") + suffix
        if name not in reader.topics:
            raise BagError(f"{reader.path}: no {name} in the bag (it has {', '.join(sorted(reader.topics))})")
        return name
    found = [t for t, info in reader.topics.items() if t.endswith(suffix) and info.msg_type == ARRAY_TYPE]
    if not found:
        raise BagError(f"{reader.path}: no {ARRAY_TYPE} topic .../{suffix.lstrip('/')} in the bag "
                       f"(not a piezoarm run? it has {', '.join(sorted(reader.topics)) or 'no topics'})")
    if len(found) > 1:
        raise BagError(f"{reader.path}: several {suffix.lstrip('/')} topics ({', '.join(sorted(found))}): "
                       "give --namespace")
    return found[0]


def _step(msg: Any) -> int | None:
    dims = msg.layout.dim
    if len(dims) < 2 or not dims[1].label.startswith(STEP_PREFIX):
        return None
    try:
        return int(dims[1].label[len(STEP_PREFIX):])
    except ValueError:
        return None


def _read_arrays(reader: BagReader, topic: str, width: int | None) -> tuple[np.ndarray, np.ndarray, str]:
    """(steps, values, label of dim[0]) of a Float64MultiArray topic; steps are the tags, or the
    message index where there is none."""
    steps: list[int] = []
    rows: list[Any] = []
    label = ""
    for i, message in enumerate(reader.messages([topic])):
        msg = reader.decode(message)
        values = msg.data
        if width is None:
            width = len(values)
            label = msg.layout.dim[0].label if msg.layout.dim else ""
        if len(values) != width:
            raise BagError(f"{reader.path}: a message on {topic} at {message.log_time_ns} ns has "
                           f"{len(values)} values, expected {width}")
        step = _step(msg)
        steps.append(i if step is None else step)
        rows.append(values)
    if not rows:
        raise BagError(f"{reader.path}: no messages on {topic}")
    data = np.array(rows, dtype=float).reshape(len(rows), width or 0)
    return np.array(steps, dtype=float), data, label


def load_run(bag: str | os.PathLike[str], cfg: Config, *, namespace: str | None = None,
             warn: IO[str] | None = sys.stderr) -> RecordedRun:
    """Read a recorded run (see the module docstring).

    Raises
    ------
    BagError
        If the bag cannot be read, is truncated, or lacks the tip states or the voltages.
    """
    from ..core.model import build_model

    model = build_model(cfg)
    c_tip, tip_rest = model.arm.tip_output()
    dt = cfg.simulation.dt_s
    with BagReader(bag) as reader:
        if reader.truncated:
            raise BagError(f"{reader.path}: truncated (its recorder was killed?); complete it first: "
                           f"`piezoarm bag recover {reader.path.parent}`")
        if reader.message_count == 0:
            raise BagError(f"{reader.path}: the bag holds no messages")
        tip_topic = _topic(reader, TIP_SUFFIX, namespace)
        volt_topic = _topic(reader, VOLTAGE_SUFFIX, namespace)
        tip_steps, tip, _ = _read_arrays(reader, tip_topic, 6)
        u_steps, voltages, label = _read_arrays(reader, volt_topic, None)
    names = tuple(label.split(",")) if label.count(",") + 1 == voltages.shape[1] and label else tuple(
        f"patch {j + 1}" for j in range(voltages.shape[1]))
    start = c_tip @ model.arm.initial_state() + tip_rest
    if warn is not None and tip_steps[0] == 0 and not np.allclose(tip[0], start, rtol=1e-6, atol=1e-9):
        print(f"warning: {bag}: the first tip state is not the initial state of {cfg.source}: "
              "is --config the configuration of this run?", file=warn)
    return RecordedRun(Path(bag), Path(bag).name, tip_steps * dt, tip, tip_rest, u_steps * dt, voltages, names, dt)


def load_runs(bags: list[str], config: str | None, namespace: str | None = None,
              warn: IO[str] | None = sys.stderr) -> list[RecordedRun]:
    cfg = load_config(find_config(config))
    return [load_run(b, cfg, namespace=namespace, warn=warn) for b in bags]


# --------------------------------------------------------------------------- metrics

SETTLED_HOLD = 0.1
"""A run counts as settled only if it then stays in the band for this fraction of the record."""


def settling_time(t: np.ndarray, d: np.ndarray, band: float) -> float | None:
    """The first time after which ``|d|`` stays within ``band`` to the end of the record; None
    if it is not settled, or settles only in the last ``SETTLED_HOLD`` of the record (a late
    zero crossing is not settling)."""
    outside = np.flatnonzero(np.abs(d) > band)
    if outside.size == 0:
        return float(t[0])
    last = int(outside[-1])
    if last == d.size - 1:
        return None
    settled = float(t[last + 1])
    return settled if t[-1] - settled >= SETTLED_HOLD * (t[-1] - t[0]) else None


def envelope_peaks(t: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The peak ``|d|`` of each period of the dominant oscillation and its time.

    The dominant frequency is the largest non-zero bin of the spectrum of ``d - mean(d)``; the
    record is cut into whole periods (at least two samples each).
    """
    n = d.size
    if n < 8:
        return np.empty(0), np.empty(0)
    spectrum = np.abs(np.fft.rfft(d - d.mean()))
    if spectrum.size < 2 or not np.any(spectrum[1:] > 0):
        return np.empty(0), np.empty(0)
    k = int(np.argmax(spectrum[1:])) + 1
    per = max(int(round(n / k)), 2)  # samples per period (bin k is k cycles over the record)
    windows = n // per
    a = np.abs(d[: windows * per]).reshape(windows, per)
    idx = np.argmax(a, axis=1) + np.arange(windows) * per
    return t[idx], np.abs(d[idx])


DECAY_MIN_R2 = 0.5
"""A decay rate is reported only when the exponential explains at least this share of the
variation of the log envelope (or the envelope is flat, :data:`DECAY_FLAT`)."""
DECAY_MIN_PEAKS = 6
"""Fewest periods of the dominant oscillation (envelope peaks) a decay rate is fitted over: with
fewer, a slowly beating envelope fits a line by chance (three peaks of the testbed's 0.17 Hz mode
in 20 s gave R² 1.00 for an undamped run)."""
DECAY_FLAT = 0.05
"""Standard deviation of ``ln peak`` below which the envelope counts as flat (σ ≈ 0 is then the answer)."""


def decay_fit(t: np.ndarray, d: np.ndarray) -> tuple[float, float] | None:
    """``(σ, R²)`` of the least-squares fit ``ln peak = c - σ t`` over :func:`envelope_peaks`
    (``R²`` = 1 for a flat envelope); None with fewer than :data:`DECAY_MIN_PEAKS` peaks."""
    tp, peaks = envelope_peaks(t, d)
    keep = peaks > 0
    if np.count_nonzero(keep) < DECAY_MIN_PEAKS:
        return None
    x, y = tp[keep], np.log(peaks[keep])
    slope, intercept = np.polyfit(x, y, 1)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    if float(np.std(y)) < DECAY_FLAT or ss_tot == 0.0:
        return float(-slope), 1.0
    ss_res = float(np.sum((y - (intercept + slope * x)) ** 2))
    return float(-slope), 1.0 - ss_res / ss_tot


def decay_rate(t: np.ndarray, d: np.ndarray) -> float | None:
    """``σ`` (1/s) of :func:`decay_fit`, or None when the record holds fewer than
    :data:`DECAY_MIN_PEAKS` periods of the dominant oscillation or the envelope is not exponential (``R² <`` :data:`DECAY_MIN_R2`: e.g. the beating of undamped
    modes, which a line through the log peaks would report as a spurious rate)."""
    return accepted_rate(decay_fit(t, d))


def accepted_rate(fit: tuple[float, float] | None) -> float | None:
    """The ``σ`` of a :func:`decay_fit`, or None when there is no fit or ``R² <`` :data:`DECAY_MIN_R2`."""
    return None if fit is None or fit[1] < DECAY_MIN_R2 else fit[0]


def decay_entries(t: np.ndarray, d: np.ndarray) -> dict[str, float | None]:
    """The report's decay rate and fit R² in X and Y (columns of ``d``), each axis fitted once."""
    fits = {axis: decay_fit(t, d[:, col]) for axis, col in (("x", 0), ("y", 1))}
    return {**{f"decay_rate_{a}_per_s": accepted_rate(f) for a, f in fits.items()},
            **{f"decay_fit_r2_{a}": None if f is None else f[1] for a, f in fits.items()}}


def parse_window(text: str) -> tuple[float, float]:
    """``T0:T1`` (either may be empty: from the start, to the end) in seconds."""
    lo, sep, hi = text.partition(":")
    try:
        t0 = float(lo) if lo.strip() else 0.0
        t1 = float(hi) if hi.strip() else math.inf
    except ValueError:
        t0 = t1 = math.nan
    if not sep or math.isnan(t0) or math.isnan(t1) or t0 < 0 or t1 <= t0:
        raise ConfigError(f"--window {text!r} is not allowed (allowed: T0:T1 in s with 0 <= T0 < T1, "
                          "e.g. 0:5 or 10:)")
    return t0, t1


@dataclass(frozen=True)
class WindowStats:
    """The numbers of one run over one time window."""

    t0: float
    t1: float
    summary: Summary
    patches: dict[str, Summary]
    """Per patch: ``peak_v`` and ``rms_v`` are that patch's (the displacement fields repeat the run's)."""

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"t0_s": self.t0, "t1_s": self.t1}
        out.update({k: v for k, v in self.summary.as_dict().items() if k != "label"})
        out["patches"] = {name: {"peak_v": s.peak_v, "rms_v": s.rms_v} for name, s in self.patches.items()}
        return out


def window_stats(run: RecordedRun, t0: float, t1: float) -> WindowStats:
    """Peak and RMS values of ``run`` for ``t0 <= t <= t1`` (the window is cut to the record)."""
    sel = (run.t >= t0 - 1e-12) & (run.t <= t1 + 1e-12)
    sel_u = (run.t_u >= t0 - 1e-12) & (run.t_u <= t1 + 1e-12)
    if not np.any(sel):
        raise ConfigError(f"--window {t0:g}:{t1:g}: {run.name} has no samples there "
                          f"(it covers {run.t[0]:g} to {run.t[-1]:g} s)")
    d, u = run.displacement[sel], run.voltages[sel_u]
    summary = summarize_arrays(run.label, d, u)
    patches = {name: summarize_arrays(name, d, u[:, [j]]) for j, name in enumerate(run.patch_names)}
    return WindowStats(float(run.t[sel][0]), float(run.t[sel][-1]), summary, patches)


def _ratio(a: float, b: float) -> float | None:
    return a / b if b > 0 and math.isfinite(a) else None


def _clean(value: Any) -> Any:
    """JSON-safe: NaN and infinities become None."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def choose_baseline(runs: list[RecordedRun], baseline: RecordedRun | None) -> RecordedRun | None:
    """The given baseline, else the first run whose voltages are all zero (None if none is)."""
    if baseline is not None:
        return baseline
    return next((r for r in runs if not r.controlled), None)


def build_report(runs: list[RecordedRun], windows: list[tuple[float, float]] | None = None,
                 band: float | None = None, baseline: RecordedRun | None = None,
                 config: str = "") -> dict[str, Any]:
    """Every number of ``piezoarm report`` (the ``--json`` document).

    ``baseline`` must be one of ``runs`` (or None: :func:`choose_baseline`).
    """
    windows = windows or [(0.0, math.inf)]
    base = choose_baseline(runs, baseline)
    if band is None:
        ref = base if base is not None else runs[0]
        band = BAND_FRACTION * float(np.max(np.abs(ref.displacement)))
    if not (math.isfinite(band) and band > 0):
        raise ConfigError(f"--band {band!r} is not allowed (allowed: metres > 0)")
    stats = {id(r): [window_stats(r, t0, t1) for t0, t1 in windows] for r in runs}
    out_runs = []
    for run in runs:
        d = run.displacement
        entry: dict[str, Any] = {
            "bag": str(run.bag), "label": run.label, "controlled": run.controlled, "baseline": run is base,
            "samples": int(run.t.size), "duration_s": float(run.t[-1] - run.t[0]), "dt_s": run.dt,
            "patch_names": list(run.patch_names),
            "settling_time_x_s": settling_time(run.t, d[:, 0], band),
            "settling_time_y_s": settling_time(run.t, d[:, 1], band),
            **decay_entries(run.t, d),
            "windows": [],
        }
        for k, ws in enumerate(stats[id(run)]):
            w = ws.as_dict()
            if base is not None and run is not base:
                b = stats[id(base)][k].summary
                s = ws.summary
                w["ratios"] = {"rms_x": _ratio(s.rms_x, b.rms_x), "rms_y": _ratio(s.rms_y, b.rms_y),
                               "peak_x": _ratio(s.peak_x, b.peak_x), "peak_y": _ratio(s.peak_y, b.peak_y)}
            else:
                w["ratios"] = None
            entry["windows"].append(w)
        out_runs.append(entry)
    return _clean({"config": config, "band_m": band, "baseline": base.label if base is not None else None,
                   "windows": [[t0, t1] for t0, t1 in windows], "runs": out_runs})


def _volts(patch: dict[str, float] | None) -> str:
    return "-" if patch is None else f"{patch['peak_v']:.1f} / {patch['rms_v']:.1f}"


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def report_text(report: dict[str, Any], runs: list[RecordedRun], windows: list[tuple[float, float]]) -> str:
    """The plain-text tables of a report (:func:`summary_table` for the peaks and RMS values)."""
    base = next((r for r, e in zip(runs, report["runs"]) if e["baseline"]), None)
    lines: list[str] = []
    for k, (t0, t1) in enumerate(windows):
        summaries = [window_stats(r, t0, t1).summary for r in runs]
        span = f"{report['runs'][0]['windows'][k]['t0_s']:g} to {report['runs'][0]['windows'][k]['t1_s']:g} s"
        kinds = ", ".join(f"{r.label}: {'controlled' if r.controlled else 'uncontrolled (0 V)'}" for r in runs)
        lines += [f"window {span}; {kinds}; " + (f"baseline {base.label}" if base is not None else
                                                  "no baseline (no bag has all-zero voltages; give --baseline)"), ""]
        base_summary = summaries[runs.index(base)] if base is not None else None
        lines += [summary_table(summaries, base_summary), ""]
        names = list(dict.fromkeys(n for r in runs for n in r.patch_names))
        head = f"{'peak / RMS voltage [V]':<26}" + "".join(f"{n:>18}" for n in names)
        lines += [head, "-" * len(head)]
        for run, entry in zip(runs, report["runs"]):
            patches = entry["windows"][k]["patches"]
            cells = "".join(f"{_volts(patches.get(n)):>18}" for n in names)
            lines.append(f"{run.label[:25]:<26}{cells}")
        lines.append("")
    head = (f"{'run':<26}{'settling X [s]':>16}{'settling Y [s]':>16}{'decay X [1/s]':>15}{'decay Y [1/s]':>15}"
            f"{'fit R2 X':>10}{'fit R2 Y':>10}")
    lines += [f"settling to +-{report['band_m'] * 1e3:.3g} mm (- : not settled by the end); decay rate of the "
              f"peak envelope, e^(-rate t) (- : fewer than {DECAY_MIN_PEAKS} periods of the dominant oscillation "
              f"in the record, or not exponential: fit R2 < {DECAY_MIN_R2:g}, e.g. beating modes)",
              head, "-" * len(head)]
    for run, entry in zip(runs, report["runs"]):
        lines.append(f"{run.label[:25]:<26}{_fmt(entry['settling_time_x_s'], '.3f'):>16}"
                     f"{_fmt(entry['settling_time_y_s'], '.3f'):>16}{_fmt(entry['decay_rate_x_per_s'], '.4f'):>15}"
                     f"{_fmt(entry['decay_rate_y_per_s'], '.4f'):>15}{_fmt(entry['decay_fit_r2_x'], '.2f'):>10}"
                     f"{_fmt(entry['decay_fit_r2_y'], '.2f'):>10}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- CLI

def _with_baseline(bags: list[str], baseline: str | None) -> tuple[list[str], int | None]:
    """The bags to read (the baseline first if it is not among them) and the baseline's index."""
    if baseline is None:
        return list(bags), None
    for i, b in enumerate(bags):
        try:
            if Path(b).resolve() == Path(baseline).resolve() or os.path.samefile(b, baseline):
                return list(bags), i
        except OSError:
            continue
    return [baseline, *bags], 0


def cmd_report(args: argparse.Namespace) -> int:
    bags, base_index = _with_baseline(args.bags, args.baseline)
    windows = [parse_window(w) for w in args.window] or [(0.0, math.inf)]
    if args.band is not None and not (math.isfinite(args.band) and args.band > 0):
        raise ConfigError(f"--band {args.band!r} is not allowed (allowed: metres > 0)")
    config = find_config(args.config)
    runs = load_runs(bags, str(config), args.namespace)
    baseline = choose_baseline(runs, runs[base_index] if base_index is not None else None)
    if baseline is not None:  # the baseline's row first
        runs = [baseline] + [r for r in runs if r is not baseline]
    report = build_report(runs, windows, args.band, baseline, str(config))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(report_text(report, runs, windows))
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from .plotting import plot_response

    bags, _ = _with_baseline(args.bags, args.baseline)
    runs = load_runs(bags, args.config, args.namespace)
    window = parse_window(args.window) if args.window else None
    plot_response(runs, args.output, window=window, title=args.title)
    print(f"figure written to {args.output} ({', '.join(r.legend for r in runs)})")
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("bags", nargs="+", metavar="BAG", help="bag directories (or .mcap files) of recorded runs")
    p.add_argument("--config", help="model YAML of the runs (default: config/testbed.yaml)")
    p.add_argument("--namespace", help="the runs' namespace (default: found from the topics, e.g. /piezoarm)")
    p.add_argument("--baseline", metavar="BAG",
                   help="the uncontrolled run (default: the first bag whose voltages are all zero)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``piezoarm plot`` and ``piezoarm report``."""
    p = sub.add_parser("plot", help="the paper's Figures 4 and 5 (tip X and Y response, voltages) from bags")
    _common(p)
    p.add_argument("-o", "--output", required=True, metavar="FILE.png", help="figure file to write")
    p.add_argument("--window", metavar="T0:T1", help="time range to draw (s; default: all)")
    p.add_argument("--title", help="figure title")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("report", help="peak/RMS, settling, decay and voltages of recorded runs, with ratios")
    _common(p)
    p.add_argument("--window", action="append", default=[], metavar="T0:T1",
                   help="time window in s (repeatable; default: the whole run), e.g. 0:5 or 10:")
    p.add_argument("--band", type=float, metavar="METERS",
                   help="settling band (default: 2%% of the baseline's largest peak displacement)")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")
    p.set_defaults(func=cmd_report)
