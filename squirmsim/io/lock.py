"""Whether a live run holds a trajectory: a probe of the run's writer lock, for readers.

A run holds an open-file-description lock (Linux ``F_OFD_SETLK``) on one byte far past
the end of its trajectory while it writes it (`squirmsim.run.WriterLock`, which this
mirrors without taking anything). The kernel drops the lock when the process dies, so a
reader can tell a live writer from a killed one, which HDF5's open-for-write mark cannot.
"""

from __future__ import annotations

import os
import struct
import sys

_BYTE = 1 << 62  # the same byte as squirmsim.run.WriterLock


def writer_alive(path) -> bool | None:
    """True while a live run holds the lock, False when none does, None if unknowable."""
    import fcntl

    if not (sys.platform.startswith("linux") and hasattr(fcntl, "F_OFD_GETLK") and struct.calcsize("P") == 8):
        return None
    try:
        fd = os.open(os.fspath(path), os.O_RDONLY)
    except OSError:
        return None
    try:
        probe = struct.pack("hhqqi4x", fcntl.F_WRLCK, os.SEEK_SET, _BYTE, 1, 0)
        got = fcntl.fcntl(fd, fcntl.F_OFD_GETLK, probe)
        return struct.unpack("hhqqi4x", got)[0] != fcntl.F_UNLCK
    except OSError:
        return None
    finally:
        os.close(fd)
