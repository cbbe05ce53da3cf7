"""The ``fluidbench`` command's first lines.  SIGINT and SIGTERM are handled before the CLI and
its libraries (numpy, pandas, GL) are imported, so a command stopped while it is still starting
exits 130 or 143 with one line, as one stopped later does (:func:`fluidbench.cli.main`), and
never with a traceback."""

import signal
import sys


class _Terminated(BaseException):
    pass


def _terminate(signum: int, frame: object) -> None:
    raise _Terminated


def run() -> int:
    """Import the CLI, then run it on ``sys.argv``; its exit code."""
    previous = signal.signal(signal.SIGTERM, _terminate)
    started = False
    try:
        from fluidbench.cli import main

        started = True
        return main()
    except (KeyboardInterrupt, _Terminated) as exc:  # before main's own handlers, or after
        sys.stderr.write("fluidbench: interrupted" + ("\n" if started else
                                                      "; nothing was written\n"))
        return 143 if isinstance(exc, _Terminated) else 130
    finally:
        signal.signal(signal.SIGTERM, previous)
