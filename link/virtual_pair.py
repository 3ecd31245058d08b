"""Two real ttys joined like a null-modem cable: a serial link without hardware.

:class:`VirtualSerialPair` opens two pseudo-terminals and copies bytes between
their master sides in a thread, paced at the configured baud rate (10 bits per
byte: start, 8 data, stop), so a 115200-baud test carries no more than a real
115200-baud cable would. Each end is a stable symlink (``a_path``,
``b_path``) to a ``/dev/pts/N`` slave, opened by path like any serial device.

:meth:`unplug` closes the ptys and removes the symlinks, as pulling a USB
adapter does: the ends' open file descriptors fail with EIO. :meth:`replug`
creates fresh ptys behind the same symlinks, so a program that reopens the
same path resumes.
"""
from __future__ import annotations

import os
import select
import tempfile
import threading
import time
import tty
from pathlib import Path


class VirtualSerialPair:
    """A paced pty bridge (see module docstring).

    Parameters
    ----------
    baudrate : int
        Pacing of the bridge (bytes/s = baudrate / 10); 0 disables pacing.
    directory : str, optional
        Where the two symlinks live (default: a fresh temporary folder).
    trace : bool
        Keep, for each chunk carried, ``(from_a, read_ns, delivered_ns, data)`` in :attr:`trace`
        (``time.monotonic_ns``): when the bridge read it and when its last byte was handed to the
        other end, for benchmarks that split a link's latency into wire and the rest.
    """

    def __init__(self, baudrate: int = 115200, directory: str | None = None, trace: bool = False) -> None:
        self.baudrate = baudrate
        self.trace: list[tuple[bool, int, int, bytes]] | None = [] if trace else None
        self._dir = Path(directory or tempfile.mkdtemp(prefix="lipcap-tty-"))
        self.a_path = str(self._dir / "ttyA")
        self.b_path = str(self._dir / "ttyB")
        self.bytes_bridged = 0
        self._fds: list[int] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.replug()

    def _open_end(self, link: str) -> tuple[int, int]:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo or line editing before a client configures it
        tmp = link + ".new"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, link)
        return master, slave

    def replug(self) -> None:
        """(Re)create both ends behind the same paths and start bridging."""
        if self._thread is not None:
            return
        ma, sa = self._open_end(self.a_path)
        mb, sb = self._open_end(self.b_path)
        self._fds = [ma, sa, mb, sb]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._bridge, args=(ma, mb, self._stop),
                                        name="lipcap-virtual-serial", daemon=True)
        self._thread.start()

    def unplug(self) -> None:
        """Stop bridging, close both ptys and remove the paths (both ends see the cable go)."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(2.0)
        self._thread = None
        for link in (self.a_path, self.b_path):
            if os.path.lexists(link):
                os.unlink(link)
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds = []

    def close(self) -> None:
        self.unplug()
        try:
            self._dir.rmdir()
        except OSError:
            pass

    def __enter__(self) -> "VirtualSerialPair":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _bridge(self, ma: int, mb: int, stop: threading.Event) -> None:
        other = {ma: mb, mb: ma}
        free_at = {ma: 0.0, mb: 0.0}  # when each direction's "wire" is free again
        while not stop.is_set():
            try:
                ready, _, _ = select.select([ma, mb], [], [], 0.05)
            except (OSError, ValueError):
                return
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except OSError:  # no client has the slave open yet (EIO): nothing to carry
                    continue
                if not data:
                    continue
                read_ns = time.monotonic_ns()
                if self.baudrate:
                    now = time.monotonic()
                    free_at[fd] = max(free_at[fd], now) + len(data) * 10.0 / self.baudrate
                    delay = free_at[fd] - now
                    if delay > 0 and stop.wait(delay):
                        return
                view = memoryview(data)
                while view and not stop.is_set():
                    try:
                        n = os.write(other[fd], view)
                    except BlockingIOError:
                        stop.wait(0.001)
                        continue
                    except OSError:
                        break
                    view = view[n:]
                self.bytes_bridged += len(data)
                if self.trace is not None:
                    self.trace.append((fd == ma, read_ns, time.monotonic_ns(), data))
