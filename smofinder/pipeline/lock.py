"""The writer lock: at most one ``index`` / ``ingest`` / ``reindex`` run per index folder.

The lock is an exclusive ``flock`` on ``DIR/writer.lock``.  The kernel drops
it when the holder exits, however it exits (``kill -9`` included), so it can
never be left stale.  While held, the file names its holder (pid, host,
command, start time) for the message a second writer prints.  Readers never
take it: they rely on the atomic manifest swap and the grace period of
retired shards (:mod:`smofinder.pipeline.lifecycle`).

On NFS, Linux turns ``flock`` into an NFS byte-range lock, which NFSv4 (and
v3 with lockd) honours across machines; on storage without working locks,
run all writers of one index on one machine.
"""
from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator
from smofinder.core.errors import LockBusy, ManifestError, writing

LOCK_FILE = "writer.lock"
POLL_SECONDS = 0.2
_held: set[int] = set()  # the lock descriptors this process holds open


def close_in_child() -> None:
    """In a process forked from a writer (its ingest helpers): close the lock's
    descriptors it inherited, so that the lock goes when the writer does, and
    nothing but the writer can keep it (closing a copy never releases it)."""
    for fd in list(_held):
        try:
            os.close(fd)
        except OSError:
            pass
    _held.clear()


def _holder(fd: int) -> str:
    os.lseek(fd, 0, os.SEEK_SET)
    text = os.read(fd, 4096).decode(errors="replace").strip()
    return text or "a process that has not said who it is yet"


@contextmanager
def writer_lock(directory: str | Path, command: str, wait: float | None = None,
                on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold the writer lock of ``directory`` for the ``with`` block.

    ``wait`` is how many seconds to wait for another writer to finish:
    ``None`` as long as it takes, ``0`` not at all.  Raises :class:`LockBusy`
    (naming the holder) when the wait runs out; ``on_wait(message)`` is
    called once if this writer has to wait."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    try:  # never through a symbolic link: the lock file is the folder's own
        fd = os.open(directory / LOCK_FILE, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as e:
        raise ManifestError(f"{directory / LOCK_FILE}: cannot open the writer lock ({e.strerror or e}"
                            f"{'; it is a symbolic link, not a file of the index folder' if e.errno == errno.ELOOP else ''})"
                            ) from None
    _held.add(fd)
    try:
        deadline = None if wait is None else time.monotonic() + wait
        told = False
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                who = _holder(fd)
                if deadline is not None and time.monotonic() >= deadline:
                    raise LockBusy(f"another writer is working on {directory}: {who}; "
                                   f"try again later (or wait for it with --wait)") from None
                if on_wait and not told:
                    on_wait(f"waiting for the writer lock of {directory}, held by {who}")
                    told = True
                time.sleep(POLL_SECONDS)
        since = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        with writing(directory / LOCK_FILE):
            os.write(fd, f"pid {os.getpid()} on {socket.gethostname()}, '{command}' since {since}\n".encode())
        try:
            yield
        finally:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        _held.discard(fd)
        os.close(fd)
