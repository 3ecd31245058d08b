"""pyserial transport: ports chosen by URL, a sender that never blocks its caller, a
reader thread, and both surviving unplug/replug.

Ports are opened with :func:`serial.serial_for_url`, so ``/dev/ttyUSB0``, a pty
path, ``loop://`` and ``socket://127.0.0.1:PORT`` are configuration, not code.

When a port fails (cable pulled, device node gone, peer closed), the thread
reports ``"lost"``, closes it, and reopens **the same URL** with exponential
backoff (``"retry"`` events) until it works again (``"connected"``). Events go
to an ``on_event(kind, detail)`` callback and to the ``lipcap.link`` logger.
"""
from __future__ import annotations

import collections
import errno
import logging
import os
import select
import threading
import time
from pathlib import Path
from typing import Callable

import serial

from lipcap.errors import LipcapError

from .codec import COEFFS, Decoder, Message, encode

log = logging.getLogger("lipcap.link")

DEFAULT_BAUD = 115200
EventCallback = Callable[[str, str], None]


class LinkError(LipcapError):
    """A link that cannot work as given (an unknown URL scheme, a file, a port another program holds)."""


def check_link_url(url: str) -> None:
    """Refuse at once a link that can never work; a device path that does not exist yet is fine
    (an unplugged USB adapter appears when it is plugged in, and the link waits for it).

    Raises
    ------
    LinkError
        For an unknown ``scheme://``, a folder, or a regular file.
    """
    if "://" in url:
        try:
            serial.serial_for_url(url, do_not_open=True)
        except (ValueError, serial.SerialException) as exc:
            raise LinkError(f"link {url}: {exc} (use a device path such as /dev/ttyUSB0, loop:// or "
                            f"socket://HOST:PORT)") from None
        return
    path = Path(url)
    if path.is_dir():
        raise LinkError(f"link {url} is a folder, not a serial device")
    if path.exists() and path.is_file():
        raise LinkError(f"link {url} is a regular file, not a serial device (to replay a capture, use "
                        f"'lipcap link decode')")


def holders(device: str) -> list[str]:
    """Processes that have ``device`` open, as ``"pid N (command)"`` (Linux /proc; others: none)."""
    try:
        target = os.path.realpath(device)
    except OSError:
        return []
    found = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            if any(os.path.realpath(fd) == target for fd in (proc / "fd").iterdir()):
                cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
                found.append(f"pid {proc.name} ({cmd[:80]})")
        except OSError:
            continue
    return found


def open_port(url: str, baudrate: int = DEFAULT_BAUD, timeout: float = 0.05,
              write_timeout: float | None = 0.5) -> serial.SerialBase:
    """Open a serial port by URL or path (raises :class:`serial.SerialException` when it cannot).

    A device path is locked (``flock``, pyserial's ``exclusive``): a second reader would split
    the bytes with the first, each seeing half the frames."""
    extra = {} if "://" in url else {"exclusive": True}
    return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout, write_timeout=write_timeout,
                                 do_not_open=False, **extra)


class _Reconnecting:
    """Open/close/backoff shared by the sender and the receiver."""

    def __init__(self, url: str, baudrate: int, on_event: EventCallback | None,
                 backoff: tuple[float, float], name: str) -> None:
        check_link_url(url)
        self.url, self.baudrate = url, baudrate
        self._on_event = on_event
        self._backoff = backoff
        self._stop = threading.Event()
        self.connected = threading.Event()
        self.lost = threading.Event()  # set on every loss, for callers that wait on it
        self.reconnects = 0  # connections after the first one
        self._ever_connected = False
        # Set when the port is locked by another program (see :func:`open_port`); ``busy_detail``
        # says who holds it. The link keeps trying: the other program may let go.
        self.busy = threading.Event()
        self.busy_detail = ""
        self.port: serial.SerialBase | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def check_not_taken(self) -> None:
        """Raise :class:`LinkError` if the port has never opened because another program holds it
        (for a program starting up: a second display on the same port should end, not wait)."""
        if self.busy.is_set() and not self._ever_connected:
            raise LinkError(self.busy_detail)

    def _event(self, kind: str, detail: str) -> None:
        log.info("%s %s: %s", self._thread.name, kind, detail)
        if self._on_event is not None:
            self._on_event(kind, detail)

    def start(self):
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout)
        self._close()

    def _close(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except Exception:  # noqa: BLE001 - a dying port may fail to close; it is gone either way
                pass
            self.port = None
        self.connected.clear()

    def _connect(self) -> bool:
        """Open the port, retrying with backoff; False when stopped first."""
        delay, attempt = self._backoff[0], 0
        while not self._stop.is_set():
            try:
                self.port = open_port(self.url, self.baudrate)
                if self._ever_connected:  # however many tries it took, even none failed
                    self.reconnects += 1
                self._ever_connected = True
                self.busy.clear()
                self.connected.set()
                self.lost.clear()
                self._event("connected", self.url)
                self._on_connect()
                return True
            except (serial.SerialException, OSError, ValueError) as exc:
                attempt += 1
                if getattr(exc, "errno", None) in (errno.EAGAIN, errno.EWOULDBLOCK):
                    who = ", ".join(holders(self.url)) or "another program"
                    self.busy_detail = f"{self.url} is held by {who}: close it first (two readers split the bytes)"
                    if not self.busy.is_set():
                        self.busy.set()
                        self._event("busy", self.busy_detail)
                else:
                    self._event("retry", f"{self.url}: {exc}; next try in {delay:.2f} s")
                self._stop.wait(delay)
                delay = min(delay * 2, self._backoff[1])
        return False

    def _lose(self, exc: BaseException) -> None:
        self._close()
        self.lost.set()
        self._event("lost", f"{self.url}: {exc}")

    def _on_connect(self) -> None:
        pass

    def _run(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError


_REST = object()  # queue entry: the end of a pose that send() could write only in part


class Sender(_Reconnecting):
    """Sends messages from a background thread; :meth:`send` never blocks.

    Pose messages (COEFFS) are *latest wins*: a pose not yet written when a
    newer one arrives is dropped (``replaced`` counts them), so a slow link
    shows the newest pose instead of a growing backlog. Control messages
    (HELLO, STATUS) queue in order and go first. ``hello`` (optional) builds
    the HELLO sent after every (re)connect and again every ``hello_every_s``
    seconds, so a display that (re)opens its end later still learns who is talking.

    With ``write_in_caller`` (the default) a pose is written by :meth:`send` itself when the port
    is a device or pty, nothing is queued before it, no HELLO is due and the port takes all of it
    at once (a non-blocking write): the hand-over to the sending thread (a wake-up, then the
    interpreter lock) was the run's largest scheduling delay on a loaded machine. Anything else
    goes through the thread as before, and ``send`` still never blocks (``direct`` counts these).
    """

    def __init__(self, url: str, baudrate: int = DEFAULT_BAUD, on_event: EventCallback | None = None,
                 backoff: tuple[float, float] = (0.05, 2.0),
                 hello: Callable[[], Message] | None = None, hello_every_s: float = 2.0,
                 write_in_caller: bool = True) -> None:
        super().__init__(url, baudrate, on_event, backoff, "lipcap-link-sender")
        self._hello_every = hello_every_s
        self._last_hello = 0.0
        self._cond = threading.Condition()
        self._write_lock = threading.Lock()  # one writer at a time: the thread or send()
        self._write_in_caller = write_in_caller
        self.direct = 0  # poses written by send() itself
        self._pose: tuple[Message, bytes] | None = None
        self._control: collections.deque[tuple[Message | None, bytes]] = collections.deque(maxlen=64)
        self._hello = hello
        self.sent = 0
        self.replaced = 0
        self.bytes_sent = 0
        self.write_timeouts = 0
        self.idle = threading.Event()
        self.idle.set()

    def send(self, msg: Message) -> None:
        """Queue a message, or write a pose at once (encoding errors raise here, in the caller's
        thread)."""
        frame = encode(msg)
        if msg.type == COEFFS and self._write_in_caller and self._write_now(frame):
            return
        with self._cond:
            if msg.type == COEFFS:
                if self._pose is not None:
                    self.replaced += 1
                self._pose = (msg, frame)
            else:
                if self._pose is not None and msg.type_name == "STATUS":
                    # A STATUS follows the poses sent before it ("shutting down" after the last
                    # pose, not before it); HELLO may overtake them.
                    self._control.append(self._pose)
                    self._pose = None
                self._control.append((msg, frame))
            self.idle.clear()
            self._cond.notify()

    def _write_now(self, frame: bytes) -> bool:
        """Write a pose from the caller's thread if that cannot block or overtake anything;
        False: it is for the thread."""
        port = self.port
        fd = getattr(port, "fd", None)  # device paths and ptys; socket:// and loop:// use the thread
        if (not isinstance(fd, int) or not self.connected.is_set() or self._hello is not None
                and time.monotonic() - self._last_hello > self._hello_every):
            return False
        if not self._write_lock.acquire(blocking=False):  # the thread is writing
            return False
        try:
            with self._cond:
                if self._control or self._pose is not None or self.port is not port:
                    return False
            try:
                n = os.write(fd, frame)  # pyserial keeps the descriptor non-blocking
            except OSError:  # full (EAGAIN) or failing: the thread queues it, or meets the error
                return False
            self.direct += 1
            self.bytes_sent += n
            if n < len(frame):  # the rest goes before anything else, by the thread
                with self._cond:
                    self._control.appendleft((_REST, frame[n:]))
                    self.idle.clear()
                    self._cond.notify()
            else:
                self.sent += 1
            return True
        finally:
            self._write_lock.release()

    def _on_connect(self) -> None:
        self._last_hello = 0.0  # HELLO goes first on every (re)connect

    def _lose(self, exc: BaseException) -> None:
        self._last_hello = 0.0  # from now on: no pose written by send() before the next HELLO
        super()._lose(exc)

    def _next(self):
        with self._cond:
            while not self._control and self._pose is None:
                self.idle.set()
                if self._stop.is_set():
                    return None
                self._cond.wait(0.1)
            if self._control:
                return self._control.popleft()
            item, self._pose = self._pose, None
            return item

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.port is None and not self._connect():
                return
            if self._hello is not None and time.monotonic() - self._last_hello > self._hello_every:
                item = (None, encode(self._hello()))  # due again: before whatever comes next
            else:
                item = self._next()
                if item is None:
                    return
            msg, frame = item
            if msg is None or (msg is not _REST and msg.type_name == "HELLO"):
                self._last_hello = time.monotonic()
            with self._write_lock:
                try:
                    self.port.write(frame)
                    self.sent += 1
                    self.bytes_sent += len(frame)
                except serial.SerialTimeoutException:
                    self.write_timeouts += 1  # the peer is not reading: drop this one, keep the port
                except (serial.SerialException, OSError) as exc:
                    self._lose(exc)

    def flush(self, timeout: float = 2.0) -> bool:
        """Wait until everything queued has been written (or ``timeout``)."""
        return self.idle.wait(timeout)


class Receiver(_Reconnecting):
    """Reads a port in a background thread and hands each valid message to ``on_message``.

    ``on_message(msg, received_monotonic_ns)`` runs in the reader thread.
    Decoding statistics are in :attr:`decoder` (``decoder.stats``).

    With ``in_caller``, a device or pty port is read by the caller instead, through :meth:`poll`
    (``on_message`` is then not called for it): a loop that waits for the next pose anyway wakes
    once when it arrives instead of twice (the reader thread, then the loop), and each wake-up on
    a loaded machine can wait for a core. The thread still opens the port and reopens it after a
    loss; ``socket://`` and ``loop://`` ports are read by the thread as before
    (:attr:`caller_reads` says which).
    """

    def __init__(self, url: str, on_message: Callable[[Message, int], None],
                 baudrate: int = DEFAULT_BAUD, on_event: EventCallback | None = None,
                 backoff: tuple[float, float] = (0.05, 2.0), in_caller: bool = False) -> None:
        super().__init__(url, baudrate, on_event, backoff, "lipcap-link-receiver")
        self._on_message = on_message
        self.decoder = Decoder()
        self._in_caller = in_caller
        self._decode_lock = threading.Lock()  # the caller decodes, the thread resets on reconnect
        self._caller_port = threading.Event()  # set while the caller reads the open port

    @property
    def caller_reads(self) -> bool:
        """True while the open port is read by :meth:`poll`, not by the thread."""
        return self._caller_port.is_set()

    def _on_connect(self) -> None:
        with self._decode_lock:
            self.decoder.reset_sequence()

    def poll(self, timeout: float) -> list[tuple[Message, int]]:
        """Wait up to ``timeout`` s for a complete message, then read all that has come: the
        messages with their receive time (``time.monotonic_ns``). Bytes of a frame still on its
        way are kept and waited for. A failing port is handed to the thread to reopen. Returns at
        once with nothing when the caller does not read the port (not ``in_caller``, not
        connected, or a port the thread reads)."""
        port = self.port
        fd = getattr(port, "fd", None)
        if not self._caller_port.is_set() or not isinstance(fd, int):
            return []
        deadline = time.monotonic() + max(timeout, 0.0)
        out: list[tuple[Message, int]] = []
        for _ in range(64):  # a backlog is decoded in bounded pieces, the rest next time
            try:
                if not select.select([fd], [], [], 0.0 if out else max(deadline - time.monotonic(), 0.0))[0]:
                    break
                chunk = os.read(fd, 4096)
                if not chunk:  # readable yet empty: the other end has gone (as pyserial judges it)
                    raise OSError(errno.EIO, "the port returned no data after reporting data")
            except BlockingIOError:
                continue
            except (OSError, ValueError) as exc:  # EIO: the cable went; ValueError/EBADF: closed under us
                if self.port is port:
                    self._lose(exc)
                break
            now = time.monotonic_ns()
            with self._decode_lock:
                out += [(m, now) for m in self.decoder.feed(chunk)]
        return out

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.port is None and not self._connect():
                return
            port = self.port
            if self._in_caller and isinstance(getattr(port, "fd", None), int):
                # The caller reads (poll); this thread reopens the port once it is lost.
                self._caller_port.set()
                while not self._stop.is_set() and self.port is port:
                    self.lost.wait(0.1)
                self._caller_port.clear()
                continue
            try:
                chunk = self.port.read(max(1, self.port.in_waiting))
            except (serial.SerialException, OSError, TypeError) as exc:
                # TypeError: pyserial's loop/socket handlers after close
                self._lose(exc)
                continue
            if chunk:
                now = time.monotonic_ns()
                for msg in self.decoder.feed(chunk):
                    self._on_message(msg, now)
