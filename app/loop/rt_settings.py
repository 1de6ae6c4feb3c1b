"""Real-time settings for the loop process; each says whether it could be applied.

The application works without any of them. SCHED_FIFO is taken by default where this
user may use it (``sched_fifo: auto``); the others a lab enables in its lab file
(``realtime:``). Every record reports what was actually in force (``rt_*`` attributes).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import resource
import struct
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Literal, Protocol

__all__ = [
    "NO_RT_NOTICE",
    "CpuPlan",
    "RealtimeRequest",
    "RealtimeState",
    "apply_realtime",
    "cpu_plan",
    "fifo_permission",
    "keep_off",
    "main_priority",
    "steal_ms",
]

#: what a run without real-time priority says, once, on the terminal and in the record
NO_RT_NOTICE = (
    "no real-time priority: timing degrades when other programs run; see docs/realtime.md"
)
#: bit of CAP_SYS_NICE in /proc/self/status CapEff (linux/capability.h)
_CAP_SYS_NICE = 23


class RealtimeRequest(Protocol):
    """What the loop process may ask of the OS (the lab file's ``realtime:`` section)."""

    @property
    def sched_fifo(self) -> bool | Literal["auto"]: ...
    @property
    def fifo_priority(self) -> int: ...
    @property
    def fifo_spin_us(self) -> int: ...
    @property
    def fifo_spin_max_us(self) -> int: ...
    @property
    def deadline_phase(self) -> bool: ...
    @property
    def cpu_affinity(self) -> tuple[int, ...]: ...
    @property
    def cpu_dma_latency(self) -> bool: ...
    @property
    def lock_memory(self) -> bool: ...
    @property
    def isolate_loop_cpu(self) -> bool: ...
    @property
    def main_nice(self) -> int: ...
    @property
    def slice_us(self) -> int: ...
    @property
    def timerslack_ns(self) -> int: ...
    @property
    def own_autogroup(self) -> bool: ...


_MCL_CURRENT, _MCL_FUTURE = 1, 2


@dataclass
class RealtimeState:
    """What was applied; keeps ``/dev/cpu_dma_latency`` open (closing it releases the request)."""

    report: dict[str, str] = field(default_factory=dict)
    #: the loop runs on CPUs of its own (a :class:`CpuPlan` was applied)
    own_cpu: bool = False
    _dma: IO[bytes] | None = None

    def release(self) -> None:
        if self._dma is not None:
            self._dma.close()
            self._dma = None


@dataclass(frozen=True)
class CpuPlan:
    """Where a real-time run's processes go: the loop on ``loop``, the rest on ``others``.

    Why: on a machine with few CPUs the loop process spins to its deadlines, and every
    wake-up of another process on its CPU (the display, the recorder, a CAN process) can
    preempt it for hundreds of microseconds. With a CPU of its own it is preempted only
    by the kernel and by programs that are not trackexp.
    """

    loop: frozenset[int]
    others: frozenset[int]

    def describe(self) -> str:
        return f"loop on CPU {_cpus(self.loop)}, the rest of trackexp on {_cpus(self.others)}"


def _cpus(cpus: frozenset[int]) -> str:
    return ",".join(str(c) for c in sorted(cpus))


def cpu_plan(
    cfg: RealtimeRequest, permission: Callable[[], tuple[bool, str]] | None = None
) -> CpuPlan | None:
    """The placement for this machine, or None (one CPU, not asked for, or no SCHED_FIFO).

    ``cpu_affinity``, when given, names the loop's CPUs; otherwise, with
    ``isolate_loop_cpu``, the loop takes the last CPU this process may use. Only for a
    loop that will have SCHED_FIFO (``permission``: :func:`fifo_permission` by default):
    at normal priority a CPU kept free of trackexp's other processes was measured worse
    than sharing every CPU, idle and under load (docs/realtime.md).
    """
    if cfg.sched_fifo is False or not (permission or fifo_permission)()[0]:
        return None
    try:
        allowed = frozenset(os.sched_getaffinity(0))
    except (OSError, AttributeError):
        return None
    if cfg.cpu_affinity:
        loop = frozenset(cfg.cpu_affinity) & allowed
        if not cfg.isolate_loop_cpu:
            return None  # the loop's own affinity is applied by apply_realtime alone
    elif cfg.isolate_loop_cpu and len(allowed) >= 2:
        loop = frozenset({max(allowed)})
    else:
        return None
    others = allowed - loop
    if not loop or not others:
        return None
    return CpuPlan(loop, others)


def keep_off(cpus: frozenset[int]) -> Callable[[], None]:
    """Move every thread of this process to ``cpus``; returns what puts them back."""
    saved: dict[int, set[int]] = {}
    for task in Path("/proc/self/task").iterdir():
        tid = int(task.name)
        try:
            saved[tid] = os.sched_getaffinity(tid)
            os.sched_setaffinity(tid, cpus)
        except OSError:  # a thread that ended meanwhile
            continue

    def restore() -> None:
        for tid, mask in saved.items():
            try:
                os.sched_setaffinity(tid, mask)
            except OSError:
                pass
        # threads started meanwhile (the recorder's) inherited ``cpus``; they end with the run

    return restore


def fifo_permission() -> tuple[bool, str]:
    """Whether this process may ask for SCHED_FIFO, and why (root, CAP_SYS_NICE, rtprio).

    The kernel has the last word (a container may drop the capability, a cgroup may give
    real-time tasks no runtime): :func:`apply_realtime` tries, and reports a refusal.
    """
    if os.geteuid() == 0:
        return True, "root"
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:") and int(line.split()[1], 16) >> _CAP_SYS_NICE & 1:
                return True, "CAP_SYS_NICE"
    except (OSError, ValueError):
        pass
    soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    if soft == resource.RLIM_INFINITY or soft > 0:
        return True, f"RLIMIT_RTPRIO {'unlimited' if soft == resource.RLIM_INFINITY else soft}"
    return False, "not root, no CAP_SYS_NICE, RLIMIT_RTPRIO 0"


def _rtprio_limit() -> int:
    soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return 99 if soft == resource.RLIM_INFINITY else int(soft)


def _apply_fifo(cfg: RealtimeRequest, r: dict[str, str]) -> bool:
    """SCHED_FIFO for the calling process as ``cfg.sched_fifo`` asks; fills the report."""
    r["policy"], r["priority"] = "SCHED_OTHER", "0"
    if cfg.sched_fifo is False:
        r["sched_fifo"] = "off"
        r["reason"] = "sched_fifo: false in the lab file"
        r["notice"] = NO_RT_NOTICE
        return False
    asked = "auto" if cfg.sched_fifo == "auto" else "true"
    allowed, why = fifo_permission()
    prio = cfg.fifo_priority
    if allowed and os.geteuid() != 0 and why.startswith("RLIMIT"):
        prio = min(prio, _rtprio_limit())  # what the limit allows, rather than a refusal
    if allowed:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except (OSError, AttributeError) as exc:
            allowed, why = False, f"refused by the kernel: {getattr(exc, 'strerror', exc)}"
    if not allowed:
        r["sched_fifo"] = f"not applied: {why} (needs root, CAP_SYS_NICE or RLIMIT_RTPRIO > 0)"
        r["reason"] = f"sched_fifo: {asked}; {why}"
        r["notice"] = NO_RT_NOTICE
        return False
    helper_prio = max(1, prio - 1)
    helpers = _fifo_other_threads(helper_prio)
    r["sched_fifo"] = f"applied (priority {prio}; {helpers} I/O thread(s) at {helper_prio})"
    r["policy"], r["priority"] = "SCHED_FIFO", str(prio)
    r["reason"] = f"sched_fifo: {asked}; allowed ({why})"
    return True


class _SchedAttr(ctypes.Structure):
    """``struct sched_attr`` of sched_setattr(2)."""

    _fields_ = [
        ("size", ctypes.c_uint32),
        ("sched_policy", ctypes.c_uint32),
        ("sched_flags", ctypes.c_uint64),
        ("sched_nice", ctypes.c_int32),
        ("sched_priority", ctypes.c_uint32),
        ("sched_runtime", ctypes.c_uint64),
        ("sched_deadline", ctypes.c_uint64),
        ("sched_period", ctypes.c_uint64),
        ("sched_util_min", ctypes.c_uint32),
        ("sched_util_max", ctypes.c_uint32),
    ]


#: sched_setattr's system call number (the C library has no wrapper, Python no binding)
_SYS_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}


def request_slice(slice_us: int) -> str:
    """Ask the fair scheduler for a short time slice for the calling thread (Linux >= 6.12).

    Why: with EEVDF, a task that asks for a shorter slice gets an earlier virtual deadline
    and preempts a CPU hog when it wakes, instead of waiting for the hog's slice to end. It
    needs no privilege. Older kernels ignore the value; the report says what was asked.
    """
    import platform

    nr = _SYS_SCHED_SETATTR.get(platform.machine())
    if nr is None:
        return f"not applied: no sched_setattr number known for {platform.machine()}"
    attr = _SchedAttr()
    attr.size = ctypes.sizeof(attr)
    attr.sched_policy = os.SCHED_OTHER
    attr.sched_nice = os.getpriority(os.PRIO_PROCESS, 0)
    attr.sched_runtime = slice_us * 1000
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(nr, 0, ctypes.byref(attr), 0) != 0:
        return f"not applied: {os.strerror(ctypes.get_errno())}"
    return f"asked for {slice_us} us (fair scheduler's slice)"


#: prctl(2) options (linux/prctl.h)
_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30


def set_timer_slack(slack_ns: int) -> str:
    """Set the calling thread's timer slack to ``slack_ns`` (0: leave the default).

    Why: a normal task's sleep may end anywhere up to its timer slack after the time asked
    (50 us by default), so that the kernel can batch wake-ups; for a loop that sleeps to
    each deadline, that is most of its lateness on a quiet machine. No privilege needed;
    threads started afterwards inherit it. Returns the report (``rt_timerslack_ns``).
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        before = int(libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
        if slack_ns <= 0:
            return f"off (the default, {before} ns)"
        if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) != 0:
            return f"not applied: {os.strerror(ctypes.get_errno())}"
        now = int(libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
    except (OSError, AttributeError) as exc:
        return f"not applied: {exc}"
    return f"applied: {now} ns (was {before} ns)"


def own_autogroup() -> str:
    """Start a session of its own for the calling process (``setsid``); returns the report.

    Why: with the kernel's autogroup (``/proc/sys/kernel/sched_autogroup_enabled``), the
    fair scheduler first shares the CPUs between sessions, then between the tasks of a
    session. In the session it was started from, the loop shares its session's share with
    the display, the recorder and whatever else runs from that terminal; in a session of
    its own it gets a share of its own, and, as it sleeps most of each period, it preempts
    on waking. Without autogroup (a task in a CPU cgroup other than the root), it changes
    nothing. The loop process opens no terminal, so a session without one costs nothing;
    it already ignores the group's signals and watches its parent's pid instead.
    """
    try:
        enabled = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        enabled = False
    try:
        os.setsid()
    except OSError as exc:
        return f"not applied: setsid: {exc.strerror}"
    try:
        group = Path("/proc/self/autogroup").read_text().split()[0].lstrip("/")
    except (OSError, IndexError):
        group = "no autogroup"
    if not enabled:
        return "applied: a session of its own (setsid), but the kernel's autogroup is off"
    return f"applied: a session of its own ({group})"


def apply_realtime(cfg: RealtimeRequest, plan: CpuPlan | None = None) -> RealtimeState:
    """Apply what ``cfg`` asks for to the calling process (``plan``: the loop's CPUs).

    The report's ``policy``, ``priority``, ``reason`` (and ``notice`` without real-time
    priority) say what scheduling the loop got and why.
    """
    st = RealtimeState()
    r = st.report
    fifo = _apply_fifo(cfg, r)
    if fifo:
        r["slice"] = "not needed (SCHED_FIFO)"
    elif cfg.slice_us > 0:
        r["slice"] = request_slice(cfg.slice_us)
    else:
        r["slice"] = "off"
    r["timerslack_ns"] = set_timer_slack(cfg.timerslack_ns)
    if fifo:
        r["autogroup"] = "not needed (SCHED_FIFO)"
    elif cfg.own_autogroup:
        r["autogroup"] = own_autogroup()
    else:
        r["autogroup"] = "off"
    if plan is not None and not fifo:
        # SCHED_FIFO was expected but refused: this process inherited the CPUs of the rest
        # of trackexp, and at normal priority sharing every CPU holds best (docs/realtime.md)
        every = plan.loop | plan.others
        try:
            os.sched_setaffinity(0, set(every))
            r["cpu_affinity"] = (
                f"not applied: without SCHED_FIFO the loop may use every CPU ({_cpus(every)})"
            )
        except (OSError, ValueError) as exc:
            r["cpu_affinity"] = f"not applied: {exc}"
    elif plan is not None:
        try:
            os.sched_setaffinity(0, set(plan.loop))
            st.own_cpu = True
            r["cpu_affinity"] = f"applied: {plan.describe()}"
        except (OSError, ValueError) as exc:
            r["cpu_affinity"] = f"not applied: {exc}"
    elif cfg.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(cfg.cpu_affinity))
            r["cpu_affinity"] = f"applied {sorted(cfg.cpu_affinity)}"
        except (OSError, AttributeError, ValueError) as exc:
            r["cpu_affinity"] = f"not applied: {exc}"
    elif not fifo and cfg.isolate_loop_cpu:
        r["cpu_affinity"] = (
            "not applied: without SCHED_FIFO the loop and the rest of trackexp share every CPU"
        )
    else:
        r["cpu_affinity"] = "off"
    if cfg.lock_memory:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
                err = ctypes.get_errno()
                r["lock_memory"] = (
                    f"not applied: {os.strerror(err)} (needs CAP_IPC_LOCK or ulimit -l)"
                )
            else:
                r["lock_memory"] = "applied"
        except OSError as exc:
            r["lock_memory"] = f"not applied: {exc}"
    else:
        r["lock_memory"] = "off"
    if cfg.cpu_dma_latency:
        try:
            f = open("/dev/cpu_dma_latency", "wb", buffering=0)
            f.write(struct.pack("i", 0))
            st._dma = f
            r["cpu_dma_latency"] = "applied (0 us)"
        except OSError as exc:
            r["cpu_dma_latency"] = f"not applied: {exc.strerror} (/dev/cpu_dma_latency needs root)"
    else:
        r["cpu_dma_latency"] = "off"
    return st


@contextmanager
def main_priority(nice: int, slice_us: int = 0) -> Iterator[dict[str, str]]:
    """The main process's threads (display, recorder) at ``nice`` for the run, if allowed.

    Nice is per thread on Linux and a new thread inherits its creator's, so the recorder
    thread started during the run gets it too. Not real-time priority: the display and
    recorder block on the GPU and the disk, and a FIFO thread that spins (a display
    driver waiting for vsync) would starve the rest of the machine. Yields the report
    (``main_nice``); everything is put back afterwards.

    With ``slice_us`` the calling (display) thread also asks the fair scheduler for that
    slice (:func:`request_slice`, ``main_slice``). Why: under autogroup a nice value counts
    only against the main process's own session, not against other programs; a short slice
    lets the display preempt a CPU hog when its frame deadline wakes it, whoever runs it.
    """
    saved: dict[int, int] = {}
    report: dict[str, str] = {}
    if nice >= 0:
        report["main_nice"] = "off"
    else:
        for task in Path("/proc/self/task").iterdir():
            tid = int(task.name)
            try:
                before = os.getpriority(os.PRIO_PROCESS, tid)
                if before > nice:
                    os.setpriority(os.PRIO_PROCESS, tid, nice)
                    saved[tid] = before
            except OSError as exc:
                report["main_nice"] = (
                    f"not applied: {exc.strerror} (needs root, CAP_SYS_NICE or RLIMIT_NICE)"
                )
                break
        else:
            report["main_nice"] = f"applied: display and recorder threads at nice {nice}"
    if slice_us > 0:
        report["main_slice"] = request_slice(slice_us)
    try:
        yield report
    finally:
        if slice_us > 0 and report["main_slice"].startswith("asked"):
            request_slice(0)  # 0: the scheduler's default slice again
        for tid, before in saved.items():
            try:
                os.setpriority(os.PRIO_PROCESS, tid, before)
            except OSError:  # a thread that ended, or no right to lower it back
                pass
        # threads started meanwhile (the recorder's) inherited ``nice``; they end with the run


def _fifo_other_threads(priority: int) -> int:
    """Put the process's other threads (CAN receiver, sender) just below the loop.

    Why: they share the GIL with the loop. At normal priority a CPU hog can
    preempt one of them while it holds the GIL, and the FIFO loop then waits for
    it (priority inversion); just below the loop they finish their few
    microseconds of decoding first.
    """
    me = threading.get_native_id()
    n = 0
    for task in Path("/proc/self/task").iterdir():
        tid = int(task.name)
        if tid == me:
            continue
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            n += 1
        except OSError:
            pass
    return n


def fifo_active() -> bool:
    try:
        return os.sched_getscheduler(0) == os.SCHED_FIFO
    except (OSError, AttributeError):
        return False


def steal_ms(stat: Path = Path("/proc/stat")) -> float:
    """CPU time the hypervisor ran something else while this machine wanted its CPUs (ms,
    all CPUs, since boot; NaN where the kernel does not say).

    The difference over a run is what no setting inside the machine can prevent: on a
    virtual machine, a tick can be late because the host did not run the loop's CPU at all
    (docs/realtime.md, "the virtual machine, traced"). On a machine of its own it stays 0.
    ``/proc/stat`` counts it in clock ticks (10 ms at the usual ``USER_HZ`` of 100).
    """
    try:
        first = stat.read_text().split("\n", 1)[0].split()
        if first[0] != "cpu":
            return float("nan")
        return int(first[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")
