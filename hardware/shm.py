"""Single-producer shared memory: a seqlock for one record, and a ring of rows.

Every hand-over between the run's processes is one of these two, with one writer:

* :class:`Seqlock` -- the newest value of a few words (the CAN receiver's stick sample).
  The writer makes the version odd, writes, makes it even; a reader copies the words
  between two equal even versions. The read is *bounded*: a reader that gets no
  consistent copy within ``tries`` attempts (the writer is half-way, or died half-way)
  returns None -- "no sample" -- and never waits for the writer.
* :class:`Ring` and :class:`RingReader` -- a ring of rows whose count the writer
  publishes after each row is complete (the loop's state rows, the display rows the
  simulated stick follows). The writer never waits for a reader; a reader that fell a
  whole ring behind is told so (:class:`RingLapped`), also when the writer lapped a row
  while it was being copied.

The words live in any int64 / float64 buffer that both sides map: a
``multiprocessing`` ``RawArray`` handed to a spawned child, or a numpy view into a
``SharedMemory`` block. Nothing here takes a lock or makes a semaphore, so a process
killed at any moment leaves nothing behind that another one waits for or must unlink.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

__all__ = ["Ring", "RingLapped", "RingReader", "Seqlock", "Words", "word_view"]


class Words(Protocol):
    """An indexable buffer of numbers shared between processes (RawArray, numpy array)."""

    def __getitem__(self, i: int, /) -> Any: ...
    def __setitem__(self, i: int, value: Any, /) -> None: ...


def word_view(buf: Any, fmt: str) -> Any:
    """A flat memoryview of ``buf`` as native ``fmt`` words (``"q"``, ``"d"``, ``"B"``).

    Why: an element of a memoryview is read or written for about half the cost of a
    ctypes ``RawArray`` item or a numpy scalar, and a slice's ``tolist()`` copies several
    words in one call; the tick reads and writes shared words through these views.
    """
    # typed Any: the stubs know a memoryview's items as ints only, not as "q" or "d" words
    view: Any = memoryview(buf).cast("B")
    return view if fmt == "B" else view.cast(fmt)


class Seqlock:
    """The newest value of ``n_ints`` int64 and ``n_floats`` float64 words; one writer.

    Parameters
    ----------
    ints : Words
        ``n_ints + 1`` int64 words; word 0 is the version.
    floats : Words
        ``n_floats`` float64 words.
    tries : int
        How many attempts :meth:`read` makes before it gives up.
    """

    def __init__(self, ints: Words, floats: Words, n_ints: int, n_floats: int, tries: int = 64):
        if tries < 1:
            raise ValueError(f"tries {tries}: expected at least 1")
        self.ints = ints
        self.floats = floats
        self.n_ints = n_ints
        self.n_floats = n_floats
        self.tries = tries
        self._bind()

    def _bind(self) -> None:
        self._w = word_view(self.ints, "q")
        self._f = word_view(self.floats, "d")

    def __getstate__(self) -> dict[str, Any]:
        # the views are rebuilt on the other side (a memoryview does not pickle)
        state = self.__dict__.copy()
        del state["_w"], state["_f"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._bind()

    @classmethod
    def allocate(cls, ctx: Any, n_ints: int, n_floats: int, tries: int = 64) -> Seqlock:
        """New zeroed words from a multiprocessing context (passed to a spawned child)."""
        return cls(
            ctx.RawArray("q", n_ints + 1), ctx.RawArray("d", n_floats), n_ints, n_floats, tries
        )

    @property
    def version(self) -> int:
        """Even: complete; odd: being written (or the writer died while writing)."""
        return self._w[0]  # type: ignore[no-any-return]

    def write(self, ints: Sequence[int], floats: Sequence[float]) -> None:
        """Publish new values (the one writer only)."""
        words, values = self._w, self._f
        words[0] += 1
        for i, x in enumerate(floats):
            values[i] = x
        for i, n in enumerate(ints):
            words[i + 1] = n
        words[0] += 1

    def begin_write(self) -> None:
        """Readers get no copy from now until :meth:`end_write` (the version is odd)."""
        self._w[0] += 1

    def end_write(self) -> None:
        """The words are complete again (the version is even)."""
        self._w[0] += 1

    def read(self) -> tuple[list[int], list[float]] | None:
        """A consistent copy of the words, or None after ``tries`` failed attempts.

        None means "no sample": the caller keeps what it had and counts the miss.
        """
        got = self.read_versioned()
        return None if got is None else (got[1], got[2])

    def read_versioned(self) -> tuple[int, list[int], list[float]] | None:
        """:meth:`read`, with the (even) version the copy was taken at.

        A reader that keeps the version can later tell with one word whether its copy is
        still the newest: the one writer changes the version with every write.
        """
        words, values = self._w, self._f
        hi, nf = self.n_ints + 1, self.n_floats
        for _ in range(self.tries):
            v = words[0]
            if v & 1:
                continue
            ints = words[1:hi].tolist()
            floats = values[:nf].tolist()
            if words[0] == v:
                return v, ints, floats
        return None


class RingLapped(RuntimeError):
    """A reader fell more than a whole ring behind its writer."""

    def __init__(self, behind: int, capacity: int, what: str = "reader") -> None:
        super().__init__(f"{what} fell {behind} rows behind a ring of {capacity}")
        self.behind = behind
        self.capacity = capacity


class Ring:
    """The index side of a single-producer ring: which slot row ``k`` goes in, and the count.

    The rows themselves are the owner's (numpy columns, RawArrays); this publishes
    ``count = k + 1`` in ``words[index]`` once row ``k`` is complete.
    """

    def __init__(self, words: Words, capacity: int, index: int = 0) -> None:
        if capacity < 1:
            raise ValueError(f"capacity {capacity}: expected at least 1")
        self.words = words
        self.index = index
        self.capacity = capacity
        self._w = word_view(words, "q")

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        del state["_w"]  # rebuilt on the other side (a memoryview does not pickle)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._w = word_view(self.words, "q")

    def release(self) -> None:
        """Drop the words (before the block under them is closed)."""
        self.words = self._w = None  # type: ignore[assignment]

    def slot(self, k: int) -> int:
        return k % self.capacity

    def publish(self, k: int) -> None:
        """Row ``k`` is complete: make it (and every row before it) visible."""
        self._w[self.index] = k + 1

    @property
    def count(self) -> int:
        """Rows published so far."""
        count: int = self._w[self.index]
        return count


class RingReader:
    """One reader's position in a :class:`Ring`.

    Read with :meth:`pending` (the rows to copy), copy them, then :meth:`commit`: the
    commit re-reads the count and raises :class:`RingLapped` if the writer overwrote any
    of the copied rows meanwhile, so a copy is either whole or refused.

    The writer fills row ``count`` in its slot *before* it publishes it (the loop writes a
    tick's row from half a millisecond before its deadline on), and that slot is the one of
    row ``count - capacity``. So a reader a whole ring behind has already lost its oldest
    row: at most ``capacity - 1`` unread rows are safe to copy.
    """

    def __init__(self, ring: Ring, what: str = "reader") -> None:
        self.ring = ring
        self.what = what
        self.pos = 0

    def pending(self) -> range:
        """The row numbers published since the last commit; raises :class:`RingLapped`."""
        n = self.ring.count
        if n - self.pos >= self.ring.capacity:
            raise RingLapped(n - self.pos, self.ring.capacity, self.what)
        return range(self.pos, n)

    def commit(self, rows: range) -> None:
        """The rows of ``rows`` were copied: check they still were the published ones."""
        after = self.ring.count
        if after - rows.start >= self.ring.capacity:
            raise RingLapped(after - rows.start, self.ring.capacity, self.what)
        self.pos = rows.stop

    def skip_lapped(self) -> int:
        """Jump to the oldest row still whole in the ring; returns how many rows were lost."""
        n = self.ring.count
        lost = max(0, n - self.ring.capacity + 1 - self.pos)
        self.pos += lost
        return lost
