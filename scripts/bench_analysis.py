"""Benchmark of ``trackexp analyze`` on a 12-participant experiment (960 records).

With ``--records DIR`` it times the records in DIR (e.g. sessions made once with
``trackexp session --participant N --out DIR --fast --auto --screen none`` for N = 1..12,
which carry the full configuration text of a real record); without, it builds 960
synthetic records (12 participants x 2 displays x 40 runs, 100 Hz, 5/10/15 s run-in + 50 s,
every tick dataset filled and every attribute a real record has, with a real record's
configuration text) once, in a cache folder under the temporary directory that later runs
reuse (``--cache DIR``; ``--rebuild`` makes it again). Then it times, interleaved
repetitions of each stage:

- baseline: the former reading, ``read_record`` of every record with every attribute (about
  60) and the datasets the models need, in this process; every ratio is to this median;
- reading now: ``load_records`` (the required attributes and those the analysis uses,
  datasets read whole through h5py's low-level API), serial (``jobs=1``) and in forked
  processes (one per CPU);
- the former pooling check (PyYAML's pure-Python loader on every record's ``config_yaml``),
  on a sample of records, scaled to all of them, beside the present one;
- compute only (records in memory): the per-run analysis, the models and the sweep, serial
  and parallel;
- ``analyze`` as the command runs it, the former path (every attribute read, serial, pooled,
  then analysed in a second pass) beside the present one (``read_and_analyse``: each record
  read and analysed by one worker in one pass, then pooled, tables, report.md) serial and
  parallel, without the figures, and the figures alone (``analyze`` with minus without);
- ``trackexp analyze`` as a command (a new Python process: imports included), with and
  without the figures.

Prints per stage the median / p99 / max wall time, the CPU time of the process and its
workers (median; on a shared machine the wall time is mostly waiting for a core), the
per-run cost, the ratio to the baseline and the load average measured after the stage.

Usage: ``.venv/bin/python scripts/bench_analysis.py [--records DIR] [--repeat 3]
[--models e_de,e_de_u,e_de_lag] [--participants 12] [--runs-per-display 40] [--cache DIR]``
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import yaml

from app.analysis.definitions import Definitions
from app.analysis.models import datasets_for, resolve_models
from app.analysis.parallel import default_jobs
from app.analysis.pooling import pool_groups
from app.analysis.report import analyze
from app.analysis.runs import (
    ANALYSIS_DATASETS,
    analyse_records,
    find_records,
    load_records,
    read_and_analyse,
    sweep_values,
)
from app.analysis.sweep import sweep_table
from app.config import ExperimentConfig, LabConfig
from app.config.loader import dump_yaml, load_config
from app.record.hdf5 import RunRecord, read_record, write_record

CASES = {
    "compensatory": ("C1", "C12S1", "C12S2", "C12F1", "C12F2"),
    "pursuit": ("P1", "P12S1", "P12S2", "P12F1", "P12F2"),
}
G_OF = {"1": 0.0, "12S1": 0.5, "12S2": 2.94, "12F1": 5.88, "12F2": 100.0}
RATE = 100.0
M = 35.0
#: the attributes a real record (``trackexp session --fast``) has beyond those built below
REAL_ATTRS: dict[str, object] = {
    "measurement_s": 50.0, "steady_state_s": 30.0, "attempt": 1, "session_order": 1,
    "aborted": False, "stop_reason": "", "invalid_reason": "", "seed": 1, "stick": "sim",
    "mode": "fast", "gain_on": "input", "python_version": "3.11.7", "host": "bench",
    "end_time_utc": "2024-01-01T01:00:00Z", "ticks": 6500, "ticks_planned": 6500,
    "missed_ticks": 0, "late_period_ticks": 0, "lateness_median_us": 30.0,
    "lateness_p99_us": 60.0, "lateness_max_us": 120.0, "work_p99_us": 50.0, "overruns": 0,
    "input_torn_reads": 0, "n_faults": 0, "disk_reserve_used": False, "px_per_deg": 12.0,
    "sign": 1, "screen_w": 1920, "screen_h": 1080, "target_size_px": 64,
    "follower_size_px": 40, "background": "20,20,20", "target_color": "255,255,255",
    "follower_color": "0,200,0", "text_color": "255,255,255", "rmse_ss_deg": 1.0,
    "table_hash": "0123456789abcdef",
}  # fmt: skip


def synthetic_run(
    rng: np.random.Generator, G: float, run_in: float
) -> tuple[dict[str, np.ndarray], float]:
    """e(t) as multisine-like noise whose amplitude grows after M when G > 0, and a press."""
    n = round((run_in + 50.0) * RATE)
    t = (np.arange(n) - round(run_in * RATE)) / RATE
    freqs = np.array([0.42, 1.05, 1.88, 2.72, 3.98, 5.65, 8.17, 10.68, 14.03, 17.38])
    amps = 0.5 / np.sqrt(np.arange(1, 11))
    phases = rng.uniform(0, 2 * np.pi, freqs.size)
    e = (amps[:, None] * np.sin(freqs[:, None] * t[None, :] + phases[:, None])).sum(axis=0)
    e += 0.002 * rng.standard_normal(n)
    press = np.nan
    if G > 0:
        growth = 1.0 + 2.5 / (1.0 + np.exp(-np.clip(G * (t - M), -50, 50)))
        e *= growth
        press = M + rng.gamma(2.0, 4.0 / (1.0 + np.log1p(G)))
    elif rng.random() < 0.05:
        press = float(rng.uniform(5, 45))
    ticks = np.arange(n, dtype=np.int64)
    deadline = 1_000_000_000 + ticks * 10_000_000
    data = {
        "t": t,
        "e": e,
        "ft": e * 0.5,
        "u": e * 0.2,
        "y": -e * 0.5,
        "Kc": np.full(n, 15.0),
        "wb": np.full(n, 20.0),
        "button": (t >= press).astype(np.uint8) if np.isfinite(press) else np.zeros(n, np.uint8),
        "timing/tick": ticks,
        "timing/deadline_ns": deadline,
        "timing/wake_ns": deadline + 30_000,
        "timing/work_ns": np.full(n, 50_000, np.int64),
        "timing/missed": np.zeros(n, np.uint8),
        "input/age_s": np.full(n, 0.005),
        "input/seq": ticks // 2,
        "input/valid": np.ones(n, np.uint8),
        "input/recv_ns": deadline - 5_000_000,
        "input/angle_deg": e * 0.2,
        "events/button_press_t": [press] if np.isfinite(press) else [],
        "events/button_release_t": [press + 0.2] if np.isfinite(press) else [],
    }
    return data, press


def build(root: Path, participants: int, runs_per_display: int, seed: int = 1) -> int:
    """Write the synthetic experiment; returns the number of records."""
    rng = np.random.default_rng(seed)
    config = dump_yaml({"experiment": load_config(ExperimentConfig), "lab": load_config(LabConfig)})
    count = 0
    for p in range(1, participants + 1):
        for display, cases in CASES.items():
            folder = root / f"P{p:02d}" / display
            folder.mkdir(parents=True)
            table = [cases[0]] * (runs_per_display // 2) + [
                c for c in cases[1:] for _ in range(runs_per_display // 8)
            ]
            rng.shuffle(table)
            for k, case in enumerate(table, start=1):
                G = G_OF[case[1:]]
                run_in = float(rng.choice([5.0, 10.0, 15.0]))
                data, _ = synthetic_run(rng, G, run_in)
                attrs = {
                    **REAL_ATTRS,
                    "participant": f"P{p:02d}",
                    "display": display,
                    "case": case,
                    "G": G,
                    "realization": int(k % 5 + 1),
                    "run_in_s": run_in,
                    "M_s": M,
                    "rate_hz": RATE,
                    "run_index": k,
                    "session_order": k + (0 if display == "compensatory" else runs_per_display),
                    "session": f"S{p:02d}",
                    "training": False,
                    "complete": True,
                    "valid": True,
                    "rmse_deg": float(np.sqrt(np.mean(data["e"][data["t"] >= 0] ** 2))),
                    "config_yaml": config,
                    "software_version": "bench",
                    "start_time_utc": f"2024-01-01T00:{k // 60:02d}:{k % 60:02d}Z",
                }
                write_record(folder / f"run_{k:03d}.h5", attrs, data)
                count += 1
    return count


def cached_experiment(cache: Path, participants: int, runs: int, rebuild: bool) -> Path:
    """The synthetic experiment under `cache`, built once (a marker says it is complete)."""
    root = cache / f"sessions_{participants}x{runs}"
    marker = root / ".complete"
    if marker.is_file() and not rebuild:
        print(f"cached: {marker.read_text().strip()} under {root}")
        return root
    shutil.rmtree(root, ignore_errors=True)
    t0 = time.perf_counter()
    n = build(root, participants, runs)
    marker.write_text(f"{n} records\n")
    print(f"built {n} records in {time.perf_counter() - t0:.1f} s under {root}")
    return root


#: the stages that need the records in memory
_IN_MEMORY = {"pooling", "compute", "compute_par"}


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _cpu() -> float:
    """CPU seconds of this process and of its waited-for children (the workers)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


class Stage:
    """Wall and CPU seconds of the repetitions of one stage, with the load after each."""

    def __init__(self, key: str, name: str, fn: Callable[[], object], scale: float = 1.0) -> None:
        self.key, self.name, self.fn, self.scale = key, name, fn, scale
        self.wall: list[float] = []
        self.cpu: list[float] = []
        self.load1: list[float] = []

    def run(self) -> None:
        start, c0 = time.perf_counter(), _cpu()
        self.fn()
        self.wall.append((time.perf_counter() - start) * self.scale)
        self.cpu.append((_cpu() - c0) * self.scale)
        self.load1.append(os.getloadavg()[0])

    def line(self, runs: int, baseline: float) -> str:
        med = statistics.median(self.wall)
        p99 = float(np.percentile(self.wall, 99))
        return (
            f"| {self.name} | {med:.3f} | {p99:.3f} | {max(self.wall):.3f} | "
            f"{statistics.median(self.cpu):.3f} | {1e3 * med / runs:.2f} | {med / baseline:.2f} | "
            f"{min(self.load1):.1f}-{max(self.load1):.1f} |"
        )


class Difference(Stage):
    """Stage `a` minus stage `b`, repetition by repetition (the figures alone)."""

    def __init__(self, name: str, a: Stage, b: Stage) -> None:
        super().__init__("figures", name, lambda: None)
        self.a, self.b = a, b

    def line(self, runs: int, baseline: float) -> str:
        self.wall = [x - y for x, y in zip(self.a.wall, self.b.wall, strict=True)]
        self.cpu = [x - y for x, y in zip(self.a.cpu, self.b.cpu, strict=True)]
        self.load1 = self.a.load1 + self.b.load1
        return super().line(runs, baseline)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=Path, help="analyse these records instead of synthetic ones")
    ap.add_argument("--participants", type=int, default=12)
    ap.add_argument("--runs-per-display", type=int, default=40)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--models", default="e_de,e_de_u,e_de_lag")
    ap.add_argument("--old-pooling-sample", type=int, default=40)
    ap.add_argument(
        "--cache",
        type=Path,
        default=Path(tempfile.gettempdir()) / "trackexp_bench_analysis",
        help="folder of the synthetic records (built once; default: under the temp directory)",
    )
    ap.add_argument("--rebuild", action="store_true", help="build the synthetic records again")
    ap.add_argument(
        "--stages",
        default="read,read_par,pooling,compute,compute_par,former,now,now_par,now_par_figs,cli,cli_figs",
        help="comma-separated stages to time besides the baseline (also: old_pooling, the "
        "former pooling check; default: all others)",
    )
    args = ap.parse_args()
    d = Definitions()
    names = args.models.split(",")
    models = resolve_models(d, names)
    datasets = (*ANALYSIS_DATASETS, *datasets_for(models))
    print(f"load average before: {load()} ({os.cpu_count()} CPUs)")
    root = args.records or cached_experiment(
        args.cache, args.participants, args.runs_per_display, args.rebuild
    )
    paths, _ = find_records([root])
    n = len(paths)
    jobs = default_jobs(n)
    print(f"{n} records under {root}; models {', '.join(m.name for m in models)}; "
          f"parallel: {jobs} processes")  # fmt: skip
    for p in paths:  # warm the page cache so that the baseline is not a cold read
        read_record(p, datasets, ())
    wanted = set(args.stages.split(","))
    in_memory = load_records(paths, datasets, jobs=1) if wanted & _IN_MEMORY else []
    n_values = sweep_values(d)
    sample = paths[: args.old_pooling_sample]
    texts = [str(read_record(p, ()).attrs.get("config_yaml", "")) for p in sample]

    def old_pooling() -> None:
        for text in texts:  # what the former config_fingerprint did per record
            yaml.safe_dump(yaml.load(text, Loader=yaml.SafeLoader), sort_keys=True)

    def compute(j: int) -> None:
        sweep_table(analyse_records(in_memory, d, models=models, jobs=j), n_values)

    def pipeline(j: int | None, former: bool, plots: bool, out: Path) -> None:
        """What ``trackexp analyze`` does: read once, pool, analyse, write."""
        if former:  # every attribute, in this process; then analysed in a second pass
            loaded: list[RunRecord] = [read_record(p, datasets) for p in paths]
            pool_groups(loaded)
            analyze([root], out, d, plots=plots, loaded=loaded, models=models, jobs=j)
            return
        # as the command now: each record read and analysed in one pass, then pooled
        pairs = read_and_analyse(paths, d, root=root, models=models, jobs=j)
        loaded = [rec for rec, _ in pairs]
        pool_groups(loaded)
        analysed = [an for _, an in pairs]
        analyze([root], out, d, plots=plots, loaded=loaded, models=models, jobs=j,
                analysed=analysed)  # fmt: skip

    tmp = Path(tempfile.mkdtemp(prefix="bench_analysis_out_"))
    cli = [sys.executable, "-m", "app", "analyze", str(root), "--models", args.models]
    env = {
        **os.environ,
        "MPLBACKEND": "Agg",
        "PYTHONPATH": str(Path(__file__).resolve().parents[1]),
    }

    def command(plots: bool) -> None:
        extra = [] if plots else ["--no-plots"]
        subprocess.run([*cli, "--out", str(tmp / "cli"), *extra], check=True, env=env,
                       stdout=subprocess.DEVNULL)  # fmt: skip

    base = Stage("baseline", "baseline: former read (`read_record`, every attribute), serial",
                 lambda: [read_record(p, datasets) for p in paths])  # fmt: skip
    scale = n / max(1, len(sample))
    stages = [
        base,
        Stage("read", "read now (`load_records`), serial",
              lambda: load_records(paths, datasets, jobs=1)),
        Stage("read_par", f"read now, {jobs} processes",
              lambda: load_records(paths, datasets, jobs=jobs)),
        Stage("old_pooling", f"former pooling (x{scale:.0f} of {len(sample)} records)",
              old_pooling, scale),
        Stage("pooling", "pooling now (records in memory)", lambda: pool_groups(in_memory)),
        Stage("compute", "compute only (in memory), serial", lambda: compute(1)),
        Stage("compute_par", f"compute only, {jobs} processes", lambda: compute(jobs)),
        Stage("former", "analyze, former path (every attribute, serial), no figures",
              lambda: pipeline(1, True, False, tmp / "a")),
        Stage("now", "analyze now, serial, no figures",
              lambda: pipeline(1, False, False, tmp / "b")),
        Stage("now_par", f"analyze now, {jobs} processes, no figures",
              lambda: pipeline(jobs, False, False, tmp / "c")),
        Stage("now_par_figs", f"analyze now, {jobs} processes, with the figures",
              lambda: pipeline(jobs, False, True, tmp / "d")),
        Stage("cli", "`trackexp analyze --no-plots` (new process)", lambda: command(False)),
        Stage("cli_figs", "`trackexp analyze` (new process, figures)", lambda: command(True)),
    ]  # fmt: skip
    unknown = wanted - {st.key for st in stages}
    if unknown:
        print(f"--stages: unknown {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2
    stages = [st for st in stages if st.key in wanted or st is base]
    for r in range(args.repeat):
        for st in stages:  # interleaved: a change of the machine's load hits every stage
            st.run()
            print(f"  {st.key}: {st.wall[-1]:.3f} s wall, {st.cpu[-1]:.3f} s CPU, "
                  f"load {load()}", flush=True)  # fmt: skip
        print(f"repetition {r + 1}/{args.repeat} done, load average {load()}", flush=True)
    b = statistics.median(base.wall)
    print()
    print(f"{n} records, models {args.models}, {args.repeat} repetitions; "
          "seconds; ratio = median / the baseline's median; load = 1-min load average "
          "after each repetition of the stage (min-max)")  # fmt: skip
    print()
    print("| stage | median | p99 | max | CPU median | per run [ms] | ratio | load |")
    print("|---|---|---|---|---|---|---|---|")
    by_key = {st.key: st for st in stages}
    rows: list[Stage] = list(stages)
    if "now_par" in by_key and "now_par_figs" in by_key:
        rows.append(Difference("the figures alone (with minus without)", by_key["now_par_figs"],
                               by_key["now_par"]))  # fmt: skip
    for st in rows:
        print(st.line(n, b))
    shutil.rmtree(tmp, ignore_errors=True)
    print(f"\nload average after: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
