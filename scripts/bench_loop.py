#!/usr/bin/env python3
"""Loop timing benchmark: the application's loop under load, against a plain ``time.sleep`` loop.

Parts (``--part``, default ``realtime``):

* ``realtime``: ``--load N`` busy processes beside it (started by pid, stopped at the
  end, also on Ctrl-C), whole real-time runs of ``--seconds`` through the application
  (loop process, recorder, the off-screen display running, the simulated stick over
  CAN), at 100 Hz and 1 kHz: the default configuration (``sched_fifo: auto``); the same
  with ``sched_fifo`` off (and no nice for the display and recorder, as for a user
  without privileges); and the application with a plain ``time.sleep`` to each deadline
  (nothing prepared before it, no spin, normal priority). Prints lateness p50 / p99 /
  max, work p50 / p99, missed ticks, dropped frames, the load average beside each run,
  the ratio of each lateness p99 to the plain sleep loop's, and the goals. ``--rounds N``
  runs every configuration once a round (every other round in the reverse order, so that
  a drifting background load weighs on all alike) and adds the medians over the rounds
  and the median of the per-round ratios; ``--variant NAME:KEY=VALUE,...`` adds a
  configuration over ``sched_fifo off`` to the same rounds.
* ``run``: a real-time run of ``--run-seconds`` without display, beside a plain
  ``time.sleep`` tick loop; then the ``--fast`` speed of a full 65 s run.
* ``designs``: the loop process's designs side by side (receive thread, polled,
  receive process; sender thread or process; preparing before the deadline; a CPU of
  its own), each a whole real-time run with the display and the simulated stick over CAN.
* ``strategies``: the tick work on sleep-then-spin vs plain sleep, at 100 Hz and
  1000 Hz, idle and with a CPU hog on every core, and under SCHED_FIFO when allowed.

Timing numbers on a shared 2-core VM are noisy: compare the columns of one run, not
runs of different days.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.cli.common import open_presenter  # noqa: E402
from app.config import ExperimentConfig, LabConfig, load_config  # noqa: E402
from app.config.lab import RealtimeConfig  # noqa: E402
from app.loop.clock import MonotonicClock, PlainSleepClock  # noqa: E402
from app.loop.ring import StateRing  # noqa: E402
from app.loop.rt_settings import apply_realtime  # noqa: E402
from app.loop.runner import gc_paused  # noqa: E402
from app.loop.scheduler import Scheduler, timing_stats  # noqa: E402
from app.run.build import build_device, build_task  # noqa: E402
from app.run.plan import RunPlan  # noqa: E402


def _fmt(name: str, st) -> str:
    return (
        f"{name:<34} lateness median {st.lateness_median_us:8.1f} us  p99 {st.lateness_p99_us:8.1f} us"
        f"  max {st.lateness_max_us:9.1f} us  missed {st.missed:4d}  work median "
        f"{st.work_median_us:6.1f} us p99 {st.work_p99_us:6.1f} us"
    )


def tick_loop(clock_kind: str, rate: int, seconds: float, fifo: bool = False):
    """The application's tick work on a given wake-up strategy, in this process."""
    exp = load_config(ExperimentConfig)
    lab = load_config(LabConfig, None, {"loop.rate_hz": rate})
    run_in = 5.0
    exp_short = load_config(
        ExperimentConfig,
        None,
        {"measurement_s": max(seconds - run_in, 1.0), "M_s": 0.5, "steady_state_s": 0.5},
    )
    plan = RunPlan("compensatory", 2.94, 1, run_in, seed=1)
    ring = StateRing.local(4096)
    device = build_device(exp_short, lab, plan, "sim")
    device.start()
    rt = None
    if fifo:  # as the loop process does: after the device's threads exist
        rt = apply_realtime(RealtimeConfig(sched_fifo=True, fifo_priority=50))
        print("   ", rt.report["sched_fifo"])
    task = build_task(exp_short, lab, plan, device, ring)
    margin = 200_000 if fifo else lab.loop.spin_margin_us * 1000
    clock = MonotonicClock(margin) if clock_kind == "spin" else PlainSleepClock()
    sched = Scheduler(clock, rate, lab.loop.max_catchup_ticks)
    n = task.spec.n_ticks
    dl = np.zeros(n, np.int64)
    wk = np.zeros(n, np.int64)
    wo = np.zeros(n, np.int64)
    ms = np.zeros(n, np.uint8)
    del exp
    with gc_paused():
        start = clock.now_ns() + 10_000_000
        task.start_ns = start
        for tick in sched.ticks(n, start):
            w0 = clock.now_ns()
            task.tick(tick)
            task.finish_tick(tick.index, 0)
            k = tick.index
            wo[k] = clock.now_ns() - w0  # to the row, as the loop counts it
            task.hand_over()  # the simulated participant sees the tick
            dl[k], wk[k], ms[k] = tick.deadline_ns, tick.wake_ns, tick.missed
    device.stop()
    if rt is not None:
        rt.release()
    return timing_stats(dl, wk, wo, ms, sched.period_ns)


def _child(q, *args) -> None:
    try:
        q.put(tick_loop(*args))
    except Exception as exc:  # reported to the parent
        q.put(exc)


def in_process(*args):
    """Run ``tick_loop`` in a fresh process (as the application's loop runs)."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q, *args))
    p.start()
    res = q.get()
    p.join()
    if isinstance(res, Exception):
        raise res
    return res


def _hog(stop) -> None:
    x = 0
    while not stop.is_set():
        x += 1


class Hogs:
    """A busy process on every core."""

    def __init__(self, n: int) -> None:
        ctx = mp.get_context("spawn")
        self.stop = ctx.Event()
        self.procs = [ctx.Process(target=_hog, args=(self.stop,), daemon=True) for _ in range(n)]

    def __enter__(self) -> Hogs:
        for p in self.procs:
            p.start()
        time.sleep(0.3)
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        for p in self.procs:
            p.join()


def fifo_allowed() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return True
    except (OSError, AttributeError):
        return False


def part_run(seconds: float) -> None:
    from app.run.execute import RunOptions, execute_run

    print(
        f"== whole application, real time, {seconds:.0f} s run at 100 Hz (loop process + recorder)"
    )
    meas = seconds - 5.0
    exp = load_config(
        ExperimentConfig,
        None,
        {"measurement_s": meas, "M_s": meas / 2, "steady_state_s": min(30.0, meas / 2)},
    )
    lab = load_config(LabConfig, None, {"screen.mode": "none"})
    with tempfile.TemporaryDirectory() as d:
        res = execute_run(
            RunPlan("compensatory", 2.94, 1, 5.0, seed=1), exp, lab, Path(d), RunOptions(fast=False)
        )
    app_st = res.timing
    print(_fmt("application (sleep-then-spin)", app_st))
    plain = in_process("plain", 100, seconds)
    print(_fmt("plain time.sleep loop", plain))
    print(
        f"ratio plain/app: p99 {plain.lateness_p99_us / max(app_st.lateness_p99_us, 1e-3):.1f}x, "
        f"max {plain.lateness_max_us / max(app_st.lateness_max_us, 1e-3):.1f}x"
    )
    print()
    exp = load_config(ExperimentConfig)
    lab = load_config(LabConfig, None, {"screen.mode": "none"})
    walls = []
    with tempfile.TemporaryDirectory() as d:
        for i in range(3):
            t0 = time.perf_counter()
            execute_run(
                RunPlan("compensatory", 2.94, 1, 15.0, seed=i),
                exp,
                lab,
                Path(d),
                RunOptions(fast=True),
            )
            walls.append(time.perf_counter() - t0)
    w = float(np.median(walls))
    print(
        f"== --fast: a 65 s run (15 s run-in + 50 s) in median {w:.3f} s wall "
        f"(min {min(walls):.3f}, max {max(walls):.3f}) = {65.0 / w:.0f} simulated s per wall s, "
        "record written"
    )
    print()


#: the loop process as it first was (and what every design below changes)
_BEFORE: dict[str, object] = {
    "stick.can_receive": "thread",
    "stick.sim_sender": "thread",
    "loop.prepare_lead_us": 0,
    "realtime.isolate_loop_cpu": False,
    "realtime.sched_fifo": False,
}
_PROCESSES = {"stick.can_receive": "process", "stick.sim_sender": "process"}
_WARM_OWN_CPU = {"loop.prepare_lead_us": 500, "realtime.isolate_loop_cpu": True}

#: design name -> lab settings over _BEFORE
DESIGNS: dict[str, dict[str, object]] = {
    "baseline: rx thread + tx thread": {},
    "rx polled + tx process (1 thread)": {
        "stick.can_receive": "poll",
        "stick.sim_sender": "process",
    },
    "rx process + tx process": _PROCESSES,
    "rx + tx process, prepare 500 us": {**_PROCESSES, "loop.prepare_lead_us": 500},
    "rx + tx process, prepare, own CPU": {**_PROCESSES, **_WARM_OWN_CPU},
    "rx + tx thread, prepare, own CPU": _WARM_OWN_CPU,
}


def _design_run(settings: dict[str, object], rate: int, seconds: float):
    from app.run.execute import RunOptions, execute_run

    meas = seconds - 2.0
    exp = load_config(
        ExperimentConfig,
        None,
        {"measurement_s": meas, "M_s": meas / 2, "steady_state_s": min(30.0, meas / 2)},
    )
    lab = load_config(
        LabConfig,
        None,
        {"screen.mode": "offscreen", "loop.rate_hz": rate, **_BEFORE, **settings},
    )
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d, open_presenter(lab, "compensatory") as presenter:
        res = execute_run(
            RunPlan("compensatory", 2.94, 1, 2.0, seed=1),
            exp,
            lab,
            Path(d),
            RunOptions(fast=False, auto=True),
            presenter,
        )
    assert res.timing is not None and res.frame_summary, "the display did not run"
    return res.timing, (load0 + os.getloadavg()[0]) / 2


def part_designs(seconds: float, rounds: int) -> None:
    print(
        f"== loop-process designs: whole real-time runs of {seconds:.0f} s, off-screen display "
        f"running, simulated stick over CAN; {rounds} interleaved round(s); "
        f"{os.cpu_count()} CPUs"
    )
    for rate in (100, 1000):
        results: dict[str, list] = {name: [] for name in DESIGNS}
        loads: dict[str, list[float]] = {name: [] for name in DESIGNS}
        for _ in range(rounds):
            for name, settings in DESIGNS.items():
                st, load = _design_run(settings, rate, seconds)
                results[name].append(st)
                loads[name].append(load)
        print(f"-- {rate} Hz")
        print(
            f"{'design':<36} {'late med':>9} {'late p99':>9} {'late max':>9} {'missed':>6} "
            f"{'work med':>9} {'work p99':>9} {'p99 ratio':>9} {'load':>5}"
        )
        base = "baseline: rx thread + tx thread"

        def med(name: str, attr: str, results: dict[str, list] = results) -> float:
            return float(np.median([getattr(r, attr) for r in results[name]]))

        for name in DESIGNS:
            ratio = med(base, "work_p99_us") / max(med(name, "work_p99_us"), 1e-3)
            print(
                f"{name:<36} {med(name, 'lateness_median_us'):9.1f} "
                f"{med(name, 'lateness_p99_us'):9.1f} {med(name, 'lateness_max_us'):9.1f} "
                f"{int(med(name, 'missed')):6d} {med(name, 'work_median_us'):9.1f} "
                f"{med(name, 'work_p99_us'):9.1f} {ratio:8.2f}x {np.mean(loads[name]):5.2f}"
            )
        print("(us; medians over rounds; p99 ratio = baseline work p99 / design work p99)")
        print()


def part_strategies(seconds: float) -> None:
    cores = os.cpu_count() or 2
    fifo = fifo_allowed()
    for load in ("idle", "loaded"):
        for rate in (100, 1000):
            print(
                f"== tick work at {rate} Hz, {load}{f' ({cores} CPU hogs)' if load == 'loaded' else ''}, {seconds:.0f} s each"
            )
            hogs = Hogs(cores) if load == "loaded" else None
            if hogs:
                hogs.__enter__()
            try:
                spin = in_process("spin", rate, seconds)
                plain = in_process("plain", rate, seconds)
                print(_fmt("sleep-then-spin", spin))
                print(_fmt("plain time.sleep", plain))
                print(
                    f"ratio plain/spin: p99 {plain.lateness_p99_us / max(spin.lateness_p99_us, 1e-3):.1f}x"
                )
                if fifo:
                    ff = in_process("spin", rate, seconds, True)
                    print(_fmt("sleep-then-spin, SCHED_FIFO", ff))
                    print(
                        f"ratio plain/FIFO: p99 {plain.lateness_p99_us / max(ff.lateness_p99_us, 1e-3):.1f}x"
                    )
                else:
                    print("SCHED_FIFO: not permitted for this user (needs CAP_SYS_NICE or rtprio)")
            finally:
                if hogs:
                    hogs.__exit__()
            print()


#: the configurations of ``--part realtime``: name -> lab settings
REALTIME_CONFIGS: dict[str, dict[str, object]] = {
    "default (sched_fifo auto)": {},
    "sched_fifo off": {"realtime.sched_fifo": False, "realtime.main_nice": 0},
    "plain time.sleep loop": {
        "realtime.sched_fifo": False,
        "realtime.main_nice": 0,
        "realtime.isolate_loop_cpu": False,
        "loop.spin_margin_us": 0,
        "loop.nap_us": 0,
        "loop.prepare_lead_us": 0,
        "loop.spin_whole_period": "never",
        # what a plain loop gets: the kernel's default slice and timer slack, its session
        "realtime.slice_us": 0,
        "realtime.timerslack_ns": 0,
        "realtime.own_autogroup": False,
    },
}
PLAIN = "plain time.sleep loop"
DEFAULT = "default (sched_fifo auto)"
OFF = "sched_fifo off"


def parse_variant(text: str, base: str = OFF) -> tuple[str, dict[str, object]]:
    """``NAME:KEY=VALUE,KEY=VALUE``: a configuration over ``base`` (``sched_fifo off``, or
    the default configuration for ``--fifo-variant``)."""
    name, sep, rest = text.partition(":")
    if not sep or not name.strip():
        raise SystemExit(f"--variant {text!r}: expected NAME:KEY=VALUE[,KEY=VALUE...]")
    settings: dict[str, object] = dict(REALTIME_CONFIGS[base])
    for kv in filter(None, rest.split(",")):
        key, eq, value = kv.partition("=")
        if not eq:
            raise SystemExit(f"--variant {text!r}: {kv!r} is not KEY=VALUE")
        settings[key.strip()] = yaml.safe_load(value)
    return name.strip(), settings


class BusyProcesses:
    """``n`` processes that only keep a CPU busy, each stopped by its pid at the end."""

    def __init__(self, n: int, own_sessions: bool = False) -> None:
        self.n = n
        #: each in a session of its own: with the kernel's autogroup a group of its own,
        #: as a program started from elsewhere (the default: from the bench's session)
        self.own_sessions = own_sessions
        self.procs: list[subprocess.Popen[bytes]] = []

    def __enter__(self) -> BusyProcesses:
        for _ in range(self.n):
            self.procs.append(
                subprocess.Popen(
                    [sys.executable, "-c", "while 1: pass"], start_new_session=self.own_sessions
                )
            )
        if self.procs:
            print(f"busy processes (pids): {' '.join(str(p.pid) for p in self.procs)}")
            time.sleep(1.0)  # let the load average see them
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()
        self.procs.clear()


def _realtime_run(settings: dict[str, object], rate: int, seconds: float):
    from app.run.execute import RunOptions, execute_run

    meas = max(seconds - 2.0, 1.0)
    exp = load_config(
        ExperimentConfig,
        None,
        {"measurement_s": meas, "M_s": meas / 2, "steady_state_s": min(30.0, meas / 2)},
    )
    lab = load_config(
        LabConfig, None, {"screen.mode": "offscreen", "loop.rate_hz": rate, **settings}
    )
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d, open_presenter(lab, "compensatory") as presenter:
        res = execute_run(
            RunPlan("compensatory", 2.94, 1, 2.0, seed=1),
            exp,
            lab,
            Path(d),
            RunOptions(fast=False, auto=True),
            presenter,
        )
    assert res.timing is not None and res.frame_summary, "the display did not run"
    # the record's steal_ms: what the hypervisor took from this machine during the run
    return res, (load0 + os.getloadavg()[0]) / 2, res.steal_ms


def _realtime_run_retried(settings: dict[str, object], rate: int, seconds: float):
    """One run; once more if it failed to start (a loop process that did not become
    ready in time on a machine with many times more work than CPUs), so the round stays."""
    try:
        return _realtime_run(settings, rate, seconds)
    except RuntimeError as exc:
        print(f"   a run did not start ({exc}); once more (load average {_loadavg()})")
        return _realtime_run(settings, rate, seconds)


def part_realtime(
    load: int,
    seconds: float,
    rounds: int,
    rates: tuple[int, ...] = (100, 1000),
    extra: dict[str, object] | None = None,
    only: tuple[str, ...] = (),
    variants: dict[str, dict[str, object]] | None = None,
    load_sessions: bool = False,
) -> None:
    allowed = fifo_allowed()
    try:
        autogroup = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip()
    except OSError:
        autogroup = "?"
    print(
        f"== real time under load: {load} busy process(es)"
        f"{' (each in a session of its own)' if load_sessions else ''}"
        f" beside whole runs of {seconds:.0f} s "
        f"(off-screen display, simulated stick over CAN), {os.cpu_count()} CPUs, "
        f"SCHED_FIFO {'allowed' if allowed else 'not allowed'} for this user, {rounds} round(s)"
        f"; autogroup {'on' if autogroup == '1' else 'off'}; load average {_loadavg()} at the start"
    )
    configs: dict[str, dict[str, object]] = {}
    for name, settings in REALTIME_CONFIGS.items():
        if only and name != PLAIN and not any(w in name for w in only):
            continue
        if name != PLAIN:  # --set tries a variant; the baseline stays plain
            settings = {**settings, **(extra or {})}
        configs[name] = settings
    for name, settings in (variants or {}).items():
        configs[name] = {**settings, **(extra or {})}
    table: dict[tuple[int, str], list] = {}
    with BusyProcesses(load, load_sessions):
        for rate in rates:
            for k in range(rounds):
                # every other round in the reverse order: a slow drift of the background
                # load then weighs on every configuration alike
                names = list(configs) if k % 2 == 0 else list(reversed(configs))
                for name in names:
                    table.setdefault((rate, name), []).append(
                        _realtime_run_retried(configs[name], rate, seconds)
                    )
    table = {
        key: table[key] for rate in rates for name in configs if (key := (rate, name)) in table
    }
    print(
        f"{'rate':>5} {'configuration':<27} {'late p50':>9} {'p99':>8} {'max':>9} "
        f"{'work p50':>9} {'p99':>7} {'missed':>6} {'dropped':>7} {'p99/plain':>9} {'load':>5} "
        f"{'steal':>6}"
    )
    for (rate, name), runs in table.items():
        plain = table[(rate, PLAIN)]
        for (res, ld, steal), (pres, _pl, _ps) in zip(runs, plain, strict=True):
            st = res.timing
            ratio = st.lateness_p99_us / max(pres.timing.lateness_p99_us, 1e-3)
            print(
                f"{rate:5d} {name:<27} {st.lateness_median_us:9.1f} {st.lateness_p99_us:8.1f} "
                f"{st.lateness_max_us:9.1f} {st.work_median_us:9.1f} {st.work_p99_us:7.1f} "
                f"{st.missed:6d} {res.dropped_frames:7d} {ratio:9.2f} {ld:5.2f} {steal:6.0f}"
            )
        rt = runs[0][0].realtime
        print(f"      {'':<27} wait: {rt.get('wait_design', '?')}")
        for res, _ld, _st in runs:
            if "deadline_phase" in res.realtime:
                print(f"      {'':<27} deadline phase: {res.realtime['deadline_phase']}")
        print(
            f"      {'':<27} slice: {rt.get('slice', '?')}; timer slack: "
            f"{rt.get('timerslack_ns', '?')}; autogroup: {rt.get('autogroup', '?')}"
        )
    print(
        "(us; p99/plain: lateness p99 against the plain time.sleep loop of the same round; "
        "steal: ms of CPU time the hypervisor took from this guest during the run, all CPUs)"
    )
    if rounds > 1:
        _summary(table, rounds)
    _goals(table, allowed)
    print(f"load average at the end: {_loadavg()}")
    print()


def _loadavg() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def _ratios(table: dict[tuple[int, str], list], rate: int, name: str) -> list[float]:
    """Lateness p99 over the plain loop's, round by round."""
    return [
        r.timing.lateness_p99_us / max(p.timing.lateness_p99_us, 1e-3)
        for (r, _a, _s), (p, _b, _t) in zip(table[(rate, name)], table[(rate, PLAIN)], strict=True)
    ]


def _summary(table: dict[tuple[int, str], list], rounds: int) -> None:
    """Medians over the rounds, and the median of the per-round ratios."""
    print(f"-- medians over {rounds} interleaved rounds")
    print(
        f"{'rate':>5} {'configuration':<27} {'late p50':>9} {'p99':>8} {'max':>9} "
        f"{'work p50':>9} {'p99':>7} {'missed':>6} {'dropped':>7} {'p99/plain':>9} "
        f"{'(min-max)':>11} {'load':>11} {'steal':>9}"
    )
    for (rate, name), runs in table.items():

        def med(attr: str, runs: list = runs) -> float:
            return float(np.median([getattr(r.timing, attr) for r, _ld, _s in runs]))

        ratios = _ratios(table, rate, name)
        loads = [ld for _r, ld, _s in runs]
        steals = [st for _r, _ld, st in runs]
        print(
            f"{rate:5d} {name:<27} {med('lateness_median_us'):9.1f} {med('lateness_p99_us'):8.1f} "
            f"{med('lateness_max_us'):9.1f} {med('work_median_us'):9.1f} {med('work_p99_us'):7.1f} "
            f"{med('missed'):6.0f} {np.median([r.dropped_frames for r, _ld, _s in runs]):7.0f} "
            f"{np.median(ratios):9.2f} {f'{min(ratios):.2f}-{max(ratios):.2f}':>11} "
            f"{f'{min(loads):.1f}-{max(loads):.1f}':>11} "
            f"{f'{min(steals):.0f}-{max(steals):.0f}':>9}"
        )
    print(
        "(us; missed, dropped: medians per run; load, steal: the range of the runs' load "
        "averages and steal times, ms)"
    )


def _goals(table: dict[tuple[int, str], list], allowed: bool) -> None:
    def worst(rate: int, name: str, attr: str) -> float:
        return max(getattr(r.timing, attr) for r, _ld, _s in table[(rate, name)])

    default = "default (sched_fifo auto)"
    checks: list[tuple[str, float, float]] = []
    rates = {rate for rate, _name in table}
    names = {name for _rate, name in table}
    if allowed and rates == {100, 1000} and default in names:
        checks += [
            ("FIFO 100 Hz lateness p99 <= 100 us", worst(100, default, "lateness_p99_us"), 100),
            ("FIFO 100 Hz missed ticks == 0", worst(100, default, "missed"), 0),
            ("FIFO 100 Hz work p99 <= 60 us", worst(100, default, "work_p99_us"), 60),
            ("FIFO 1 kHz lateness p99 <= 200 us", worst(1000, default, "lateness_p99_us"), 200),
        ]
    for rate in sorted(rates) if OFF in names else ():
        ratios = _ratios(table, rate, OFF)
        # one round: that round's ratio; several: the median of the per-round ratios
        what = "median of the rounds' ratios" if len(ratios) > 1 else "ratio"
        checks.append(
            (
                f"no FIFO {rate} Hz lateness p99 <= 1/2 plain sleep's ({what})",
                float(np.median(ratios)),
                0.5,
            )
        )
    for text, value, limit in checks:
        print(f"goal {text}: {value:.2f} -> {'met' if value <= limit else 'NOT met'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--part", choices=("realtime", "run", "designs", "strategies", "all"), default="realtime"
    )
    ap.add_argument("--load", type=int, default=0, help="busy processes beside the runs")
    ap.add_argument(
        "--load-sessions",
        action="store_true",
        help="each busy process in a session of its own (with autogroup: as a program "
        "started from elsewhere, not from the bench's terminal)",
    )
    ap.add_argument(
        "--rate", type=int, action="append", help="loop rate(s) of --part realtime (100, 1000)"
    )
    ap.add_argument(
        "--configs",
        help="comma-separated words: only the configurations naming one (and the plain loop)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a lab setting for the application's configurations (not the plain sleep loop)",
    )
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="NAME:KEY=VALUE,...",
        help="--part realtime: one more configuration, over 'sched_fifo off' (repeatable)",
    )
    ap.add_argument(
        "--fifo-variant",
        action="append",
        default=[],
        metavar="NAME:KEY=VALUE,...",
        help="--part realtime: one more configuration, over the default (repeatable), e.g. "
        "'no phase:realtime.deadline_phase=false'",
    )
    ap.add_argument("--design-seconds", type=float, default=20.0, help="length of each design run")
    ap.add_argument(
        "--rounds",
        type=int,
        default=1,
        help="interleaved rounds (realtime: every configuration once a round, alternating "
        "the order; the summary takes medians, and the per-round ratios' median)",
    )
    ap.add_argument("--run-seconds", type=float, default=30.0)
    ap.add_argument(
        "--seconds", type=float, default=10.0, help="length of each run (realtime, strategies)"
    )
    a = ap.parse_args()
    a.rate = a.rate or [100, 1000]
    # SIGTERM as Ctrl-C: the busy processes are stopped either way
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    if a.part in ("realtime", "all"):
        extra = {k: yaml.safe_load(v) for k, v in (kv.split("=", 1) for kv in a.set)}
        only = tuple(a.configs.split(",")) if a.configs else ()
        variants = dict(parse_variant(v) for v in a.variant)
        variants |= dict(parse_variant(v, DEFAULT) for v in a.fifo_variant)
        part_realtime(
            a.load, a.seconds, a.rounds, tuple(a.rate), extra, only, variants, a.load_sessions
        )
    if a.part in ("run", "all"):
        part_run(a.run_seconds)
    if a.part in ("designs", "all"):
        part_designs(a.design_seconds, a.rounds)
    if a.part in ("strategies", "all"):
        part_strategies(a.seconds)


if __name__ == "__main__":
    main()
