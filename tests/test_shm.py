"""The single-producer shared-memory primitives: a bounded seqlock read, a ring that tells a
lapped reader so -- with real processes where a process's death is the point."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time

import numpy as np
import pytest

from hardware.receive_process import ReceiverProcess
from hardware.shm import Ring, RingLapped, RingReader, Seqlock
from tests.conftest import wait_for


def _write_then_hang(lock: Seqlock, flag: object) -> None:
    lock.write((11, 7), (2.5, 1.0, 0.25))
    lock.begin_write()  # half-way through the next write ...
    lock.ints[1] = 12
    flag[0] = 1  # type: ignore[index]
    time.sleep(600)  # ... and killed here


def test_a_writer_killed_mid_write_gives_no_sample_not_a_hang() -> None:
    ctx = mp.get_context("spawn")
    lock = Seqlock.allocate(ctx, 2, 3, tries=32)
    flag = ctx.RawArray("q", 1)
    child = ctx.Process(target=_write_then_hang, args=(lock, flag), daemon=True)
    child.start()
    try:
        wait_for(lambda: flag[0] == 1, timeout_s=60.0)
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.join(30)
    assert child.exitcode == -signal.SIGKILL
    assert lock.version % 2 == 1  # it died with the version odd
    assert lock.read() is None  # bounded: "no sample", at once
    # the words of the completed write were right before the half-way one began
    lock.end_write()
    assert lock.read() == ([12, 7], [2.5, 1.0, 0.25])


def test_a_consistent_read_and_a_writer_that_comes_back() -> None:
    lock = Seqlock(np.zeros(3, np.int64), np.zeros(2), 2, 2, tries=4)
    assert lock.read() == ([0, 0], [0.0, 0.0])
    lock.write((5, 6), (0.5, -1.0))
    assert lock.read() == ([5, 6], [0.5, -1.0]) and lock.version == 2
    lock.begin_write()
    assert lock.read() is None
    with pytest.raises(ValueError, match="tries 0"):
        Seqlock(np.zeros(3, np.int64), np.zeros(2), 2, 2, tries=0)


def test_the_receive_process_counts_a_torn_read_and_keeps_its_sample() -> None:
    """The owner's side over a block whose writer is half-way: the held sample, counted."""
    proc = ReceiverProcess.__new__(ReceiverProcess)  # the owner's read path, no child needed
    ctx = mp.get_context("spawn")
    proc._shared = Seqlock.allocate(ctx, 2, 3, tries=8)
    proc.torn_reads = 0
    from hardware.device import NO_SAMPLE

    proc._sample = NO_SAMPLE
    proc._version = -1
    proc._shared.write((1_000, 1), (3.0, 1.0, 0.5))
    first = proc.sample()
    assert (first.angle_deg, first.valid, first.recv_ns, first.seq) == (3.0, True, 1_000, 1)
    proc._shared.begin_write()
    assert proc.sample() is first and proc.torn_reads == 1
    assert proc.sample() is first and proc.torn_reads == 2


def test_a_ring_reader_gets_every_row_once_and_is_told_when_lapped() -> None:
    words = np.zeros(1, np.int64)
    ring = Ring(words, 4)
    data = np.zeros(4)
    reader = RingReader(ring, "recorder")
    for k in range(3):
        data[ring.slot(k)] = k
        ring.publish(k)
    rows = reader.pending()
    assert list(rows) == [0, 1, 2] and [data[k % 4] for k in rows] == [0, 1, 2]
    reader.commit(rows)
    assert list(reader.pending()) == []
    # the writer laps the reader while it copies: the copy is refused
    for k in range(3, 6):
        ring.publish(k)
    rows = reader.pending()
    assert list(rows) == [3, 4, 5]
    ring.publish(7)  # two more rows: row 3's slot was overwritten meanwhile
    with pytest.raises(RingLapped, match="recorder fell 5 rows behind a ring of 4"):
        reader.commit(rows)
    with pytest.raises(RingLapped) as info:
        reader.pending()
    assert info.value.behind == 5
    # row 4's slot is the one row 8 is being written into: rows 5-7 are what is left whole
    assert reader.skip_lapped() == 2 and list(reader.pending()) == [5, 6, 7]


def test_a_reader_a_whole_ring_behind_is_lapped_by_the_row_being_written() -> None:
    """The writer fills row ``count`` before publishing it, in the slot of the oldest row
    still counted: a copy of that row can be half old, half new, and must be refused."""
    words = np.zeros(1, np.int64)
    ring = Ring(words, 4)
    data = np.zeros(4)
    reader = RingReader(ring, "recorder")
    for k in range(3):  # three rows behind a ring of four: whole
        data[ring.slot(k)] = k
        ring.publish(k)
    rows = reader.pending()
    data[ring.slot(3)] = 3  # the writer fills row 3 (slot 3) before publishing it
    reader.commit(rows)
    assert [data[k % 4] for k in rows] == [0, 1, 2]
    for k in range(3, 6):
        ring.publish(k)
    rows = reader.pending()  # rows 3-5, while the writer goes on:
    ring.publish(6)
    data[ring.slot(7)] = 7.5  # row 7 half-written into row 3's slot, count still 7
    with pytest.raises(RingLapped, match="recorder fell 4 rows behind a ring of 4"):
        reader.commit(rows)
    with pytest.raises(RingLapped):  # and a whole ring behind is refused before copying
        reader.pending()
    assert reader.skip_lapped() == 1 and list(reader.pending()) == [4, 5, 6]


def test_the_display_rows_rehearsal_reads_the_next_slot_and_writes_nothing() -> None:
    """The loop rehearses its hand-over while it spins: the slot it will write next may
    still hold a row the sender process has not copied, so peeking must leave it alone."""
    from hardware.send_process import DisplayRows

    rows = DisplayRows(mp.get_context("spawn"), n=4)
    for k in range(6):  # the ring has wrapped: the next slot holds row 2
        rows.push(0.01 * k, 1.0 + k, 2.0 + k, 1_000 + k)
    before = (list(rows.values), list(rows.ns), rows.ring.count)
    for _ in range(3):
        rows.peek()
    assert (list(rows.values), list(rows.ns), rows.ring.count) == before
    assert rows.ring.count == 6 and rows.ring.slot(6) == 2
    assert list(rows.values[6:9]) == [0.02, 3.0, 4.0] and rows.ns[2] == 1_002
    rows.push(0.06, 7.0, 8.0, 1_006)  # the push after the rehearsals is the one that writes it
    assert list(rows.values[6:9]) == [0.06, 7.0, 8.0] and rows.ring.count == 7


def test_the_receive_process_rehearsal_copies_the_newest_sample_and_counts_no_torn_read() -> None:
    """The rehearsal takes the copy the tick then returns after checking one word; a newer
    sample, or a writer half-way, is still seen by the tick's own read."""
    from hardware.device import NO_SAMPLE

    proc = ReceiverProcess.__new__(ReceiverProcess)  # the owner's read path, no child needed
    ctx = mp.get_context("spawn")
    proc._shared = Seqlock.allocate(ctx, 2, 3, tries=8)
    proc._ctl = ctx.RawArray("q", 3)
    proc._seen = 0
    proc.torn_reads = 0
    proc._sample = NO_SAMPLE
    proc._version = -1
    proc._shared.write((1_000, 1), (3.0, 1.0, 0.5))
    proc.peek()
    copied = proc._sample
    assert (copied.seq, copied.angle_deg, copied.recv_ns) == (1, 3.0, 1_000)
    assert proc.sample() is copied and proc.torn_reads == 0  # nothing newer: the copy
    proc._shared.write((2_000, 2), (4.0, 1.0, 0.5))
    assert proc.sample().angle_deg == 4.0  # newer than the rehearsal's copy: read
    proc._shared.begin_write()  # a writer half-way: a rehearsal is no read that failed
    proc.peek()
    assert proc.torn_reads == 0
    assert proc.sample().seq == 2 and proc.torn_reads == 1  # the tick's own read is counted
    proc._shared.end_write()
    assert proc.sample().seq == 2 and proc.torn_reads == 1
