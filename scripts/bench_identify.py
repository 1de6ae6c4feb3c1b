"""Benchmark of ``trackexp identify``: many records, serial vs parallel processes.

Simulates a few closed-loop DYN1 records (known pilot, remnant P_n 0-20 %, scipy.signal on the
continuous loop: tests/identify_sim.py) and copies them to ``--records`` record files in a
temporary directory, then times in the same run:

- read: `read_record` of the datasets the identification needs (the I/O floor);
- serial: `identify_many` with one worker process;
- parallel: `identify_many` with ``--jobs`` worker processes (default: one per CPU);

alternating, ``--repeat`` times each.

Prints per-record times (median / p99 / max, measured inside the workers), the wall time of
each pass, records per second and the speed-up of parallel over serial.

Usage: ``.venv/bin/python scripts/bench_identify.py [--records 960] [--jobs N] [--distinct 8]
[--repeat 2]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import importlib  # noqa: E402

from app.identify.batch import default_jobs, identify_many  # noqa: E402
from app.identify.record import IdentifyOptions  # noqa: E402
from app.record.hdf5 import read_record  # noqa: E402

# the known-answer tests' closed-loop simulator (tests/identify_sim.py), independent of app.identify
_sim = importlib.import_module("identify_sim")
simulate_closed_loop = _sim.simulate_closed_loop
write_sim_record = _sim.write_sim_record

PARAMS = ((2.96, 0.20, 0.24, 12.37, 0.36), (3.31, 0.15, 0.23, 12.24, 0.28))


def _stats(values: list[float]) -> str:
    v = np.asarray(values) * 1000.0
    return (
        f"median {np.median(v):8.1f} ms  p99 {np.percentile(v, 99):8.1f} ms  max {v.max():8.1f} ms"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=960, help="records to identify (960)")
    ap.add_argument("--jobs", type=int, default=0, help="parallel processes (0: one per CPU)")
    ap.add_argument("--distinct", type=int, default=8, help="distinct simulated records (8)")
    ap.add_argument("--repeat", type=int, default=2, help="alternating serial/parallel passes (2)")
    args = ap.parse_args()
    jobs = args.jobs or default_jobs()
    with tempfile.TemporaryDirectory(prefix="bench_identify_") as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        sources = []
        for k in range(args.distinct):
            sim = simulate_closed_loop(PARAMS[k % 2], P_n=(0.0, 0.1, 0.2)[k % 3], seed=k + 1)
            sources.append(
                write_sim_record(d / f"src{k}.h5", sim, display=("compensatory", "pursuit")[k % 2])
            )
        paths = []
        for i in range(args.records):
            p = d / f"run{i:04d}.h5"
            shutil.copyfile(sources[i % len(sources)], p)
            paths.append(p)
        for s in sources:
            os.remove(s)
        print(
            f"{args.records} records ({args.distinct} distinct simulated, 100 Hz, "
            f"38 s each) built in {time.perf_counter() - t0:.1f} s; CPUs: {default_jobs()}"
        )
        t0 = time.perf_counter()
        read_times = []
        for p in paths:
            a = time.perf_counter()
            read_record(p, datasets=("t", "e", "u", "y", "Kc", "wb"))
            read_times.append(time.perf_counter() - a)
        read_wall = time.perf_counter() - t0
        opts = IdentifyOptions()
        # serial and parallel passes alternate so that a change of the machine's load (it is
        # shared) does not favour one of them; the median wall time of each is compared
        passes: dict[str, list] = {"serial": [], "parallel": []}
        for _ in range(args.repeat):
            passes["serial"].append(identify_many(paths, opts, jobs=1, progress=True))
            passes["parallel"].append(identify_many(paths, opts, jobs=jobs, progress=True))
        ser, par = passes["serial"], passes["parallel"]
        ok_s = sum(r.ok for r in ser[0].results)
        ok_p = sum(r.ok for r in par[0].results)
        same = all(
            a.row["K_p"] == b.row["K_p"]
            for a, b in zip(ser[0].results, par[0].results, strict=True)
        )
    print()
    n = args.records
    print(f"{'pass':24s} {'per record, inside the worker':58s} {'wall':>8s} {'rec/s':>7s}")
    print(
        f"{'read only (wall)':24s} {_stats(read_times):58s} {read_wall:7.1f}s {n / read_wall:7.1f}"
    )
    walls = {}
    for name, runs in (("serial", ser), (f"parallel {jobs}", par)):
        wall = statistics.median(b.seconds for b in runs)
        walls[name.split()[0]] = wall
        per = [x for b in runs for x in b.per_record_s]
        cpu = [x for b in runs for x in b.per_record_cpu_s]
        print(f"{name + ' (wall)':24s} {_stats(per):58s} {wall:7.1f}s {n / wall:7.1f}")
        print(f"{name + ' (CPU)':24s} {_stats(cpu):58s}")
    print()
    print(
        f"speed-up parallel / serial (median wall of {args.repeat} alternating passes each): "
        f"{walls['serial'] / walls['parallel']:.2f}x (ideal {jobs}x); load average now "
        f"{os.getloadavg()[0]:.1f} on {default_jobs()} CPUs"
    )
    print(
        f"fit / read per record: "
        f"{statistics.median(ser[0].per_record_s) / statistics.median(read_times):.0f}x; "
        f"identified: serial {ok_s}, parallel {ok_p} of {n}; identical results: {same}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
