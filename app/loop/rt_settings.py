"""Opt-in real-time settings for the loop process; each says whether it could be applied.

The application works without any of them; a lab enables them in its lab file
(``realtime:``) and every record reports what was actually in force.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Protocol

__all__ = ["CpuPlan", "RealtimeRequest", "RealtimeState", "apply_realtime", "cpu_plan", "keep_off"]


class RealtimeRequest(Protocol):
    """What the loop process may ask of the OS (the lab file's ``realtime:`` section)."""

    @property
    def sched_fifo(self) -> bool: ...
    @property
    def fifo_priority(self) -> int: ...
    @property
    def cpu_affinity(self) -> tuple[int, ...]: ...
    @property
    def cpu_dma_latency(self) -> bool: ...
    @property
    def lock_memory(self) -> bool: ...
    @property
    def isolate_loop_cpu(self) -> bool: ...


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


def cpu_plan(cfg: RealtimeRequest) -> CpuPlan | None:
    """The placement for this machine, or None (one CPU, or not asked for).

    ``cpu_affinity``, when given, names the loop's CPUs; otherwise, with
    ``isolate_loop_cpu``, the loop takes the last CPU this process may use.
    """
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


def apply_realtime(cfg: RealtimeRequest, plan: CpuPlan | None = None) -> RealtimeState:
    """Apply what ``cfg`` asks for to the calling process (``plan``: the loop's CPUs)."""
    st = RealtimeState()
    r = st.report
    if plan is not None:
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
    if cfg.sched_fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.fifo_priority))
            helpers = _fifo_other_threads(max(1, cfg.fifo_priority - 1))
            r["sched_fifo"] = (
                f"applied (priority {cfg.fifo_priority}; {helpers} I/O thread(s) at "
                f"{max(1, cfg.fifo_priority - 1)})"
            )
        except (OSError, AttributeError) as exc:
            r["sched_fifo"] = (
                f"not applied: {getattr(exc, 'strerror', exc)} (needs CAP_SYS_NICE / rtprio)"
            )
    else:
        r["sched_fifo"] = "off"
    return st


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
