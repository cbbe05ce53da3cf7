"""One peer, one subprocess: the parent's handle and the child's command loop.

A peer's native libraries (SPlisHSPlasH's bundled GL loader, Taichi's LLVM, VTK) must not share a
process with fluidbench's GL context or with each other, and a peer that segfaults must not take
the suite down.  So each tool runs in a child
(``python -m fluidbench.bench.peers MODULE TOOL PARAMS FD``) that keeps its state between
commands, and the parent drives it through the harness's workload protocol: ``setup``, ``run``
(one repetition, timed inside the child), ``info``, ``close``.

Commands go to the child's stdin, one word a line; replies come back as one JSON object a line on
a private pipe (fd FD), because peers print banners and progress on stdout.  The child's stdout
and stderr go to a log whose tail becomes the note of a crash.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from fluidbench.errors import DeviceError

COMMANDS = ("setup", "run", "info", "close")


class PeerUnavailable(DeviceError):
    """A peer could not run this point; the harness skips the point and the report says why."""


class PeerMissing(PeerUnavailable):
    """The peer's package is not installed (``pip install -e .[peers]``) or lacks a backend."""


class PeerCrashed(PeerUnavailable):
    """The peer's subprocess died (a signal, a native abort) or stopped answering in time."""


class PeerFailed(PeerUnavailable):
    """The peer raised a Python error for this point."""


class NotHere(Exception):
    """Raised inside the child: the package imports but cannot do this here (no CUDA device,
    a fluidbench stage not in this checkout).  Reported like a missing package."""


class Peer(Protocol):
    """What a tool family's factory returns, inside the child."""

    def setup(self) -> None: ...

    def run(self) -> dict[str, float]: ...

    def info(self) -> dict[str, Any]: ...


# --------------------------------------------------------------------------- parent side


class PeerProcess:
    """The parent's handle on one peer child; a harness workload (setup/run/info/close)."""

    def __init__(self, module: str, tool: str, params: Mapping[str, Any],
                 env: Mapping[str, str] | None = None, timeout: float = 300.0,
                 start_timeout: float | None = None) -> None:
        """``module`` holds the tool's factory in its ``PEERS``; ``timeout`` bounds every
        answer (``start_timeout`` the first)."""
        self.tool, self.timeout = tool, timeout
        self.log = tempfile.TemporaryFile()
        read_fd, write_fd = os.pipe()
        command = [sys.executable, "-m", "fluidbench.bench.peers", module, tool,
                   json.dumps(dict(params)), str(write_fd)]
        self.proc = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=self.log,
                                     stderr=subprocess.STDOUT, pass_fds=(write_fd,),
                                     env={**os.environ, **(env or {})})
        os.close(write_fd)
        self.fd = read_fd
        self.buffer = b""
        self.closed = False
        try:
            self.ready = self._reply(start_timeout or timeout)
        except PeerUnavailable:
            self.close()
            raise

    def setup(self) -> None:
        self._call("setup")

    def run(self) -> dict[str, float]:
        return {k: float(v) for k, v in self._call("run")["ms"].items()}

    def info(self) -> dict[str, Any]:
        return dict(self._call("info")["info"])

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write(b"close\n")
                self.proc.stdin.flush()
                self.proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        try:
            self.proc.stdin.close()
        except OSError:
            pass  # the child died with its end of the pipe unread
        os.close(self.fd)
        self.log.close()

    def _call(self, command: str) -> dict[str, Any]:
        if self.closed:
            raise PeerFailed(f"{self.tool}: the peer process is already closed")
        try:
            self.proc.stdin.write(command.encode() + b"\n")
            self.proc.stdin.flush()
        except OSError:
            pass  # it died; the read below reports how
        try:
            return self._reply(self.timeout)
        except PeerUnavailable:
            self.close()
            raise

    def _reply(self, timeout: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while b"\n" not in self.buffer:
            left = deadline - time.monotonic()
            ready = select.select([self.fd], [], [], max(0.0, left))[0] if left > 0 else []
            if not ready:
                self.proc.kill()
                self.proc.wait()
                raise PeerCrashed(f"{self.tool}: no answer within {timeout:g} s; "
                                  f"stopped it{self._tail()}")
            chunk = os.read(self.fd, 1 << 16)
            if not chunk:
                code = self.proc.wait()
                how = f"signal {-code}" if code < 0 else f"exit code {code}"
                raise PeerCrashed(f"{self.tool}: its process died ({how}){self._tail()}")
            self.buffer += chunk
        line, _, self.buffer = self.buffer.partition(b"\n")
        reply = json.loads(line)
        if "missing" in reply:
            raise PeerMissing(f"{self.tool}: {reply['missing']}")
        if "error" in reply:
            raise PeerFailed(f"{self.tool}: {reply['error']}")
        return reply

    def _tail(self, lines: int = 3) -> str:
        self.log.seek(0)
        text = self.log.read().decode(errors="replace").strip().splitlines()
        tail = " | ".join(line.strip() for line in text[-lines:] if line.strip())
        return f"; last output: {tail[-400:]}" if tail else ""


# --------------------------------------------------------------------------- child side


class Channel:
    """The child's end: commands from stdin, replies as JSON lines on the private pipe."""

    def __init__(self, fd: int) -> None:
        self.out = os.fdopen(fd, "w", buffering=1)

    def read(self) -> str:
        line = sys.stdin.readline()
        return line.strip() or "close"

    def reply(self, **message: Any) -> None:
        self.out.write(json.dumps(message, default=_plain) + "\n")
        self.out.flush()


def _plain(value: Any) -> Any:
    """NumPy scalars in replies."""
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"cannot send {type(value).__name__} to the parent")


def handle(peer: Peer, command: str, channel: Channel) -> None:
    """Answer one command (not ``close``)."""
    try:
        if command == "setup":
            peer.setup()
            channel.reply(ok=True)
        elif command == "run":
            channel.reply(ms=peer.run())
        elif command == "info":
            channel.reply(info=peer.info())
        else:
            channel.reply(error=f"unknown command {command!r} (known: {', '.join(COMMANDS)})")
    except Exception as exc:  # a peer's own error becomes a note, never a dead parent
        channel.reply(error=f"{type(exc).__name__}: {exc}")


def serve(make: Callable[[], Peer], channel: Channel) -> None:
    """Build the peer, say ready (or why not), then answer commands until ``close``.

    A peer that must own the main loop (SPlisHSPlasH calls back into Python once per step)
    offers ``serve(channel)`` itself and answers the commands from its callback.
    """
    try:
        peer = make()
    except ImportError as exc:
        channel.reply(missing=f"not installed ({exc}); pip install -e '.[peers]'")
        return
    except NotHere as exc:
        channel.reply(missing=str(exc))
        return
    except Exception as exc:
        channel.reply(error=f"{type(exc).__name__}: {exc}")
        return
    own_loop = getattr(peer, "serve", None)
    if own_loop is not None:
        own_loop(channel)
        return
    channel.reply(ready=True)
    while (command := channel.read()) != "close":
        handle(peer, command, channel)
    channel.reply(ok=True)
