"""Peers that misbehave on purpose, for tests/test_peers.py (a child imports this module)."""

import os
import signal
import time


class Steady:
    def __init__(self, params):
        self.calls = 0

    def setup(self):
        pass

    def run(self):
        self.calls += 1
        return {"grid": 1.0}

    def info(self):
        return {"N": 1, "renderer": "steady", "calls": self.calls}


class CrashesOnSecondRun(Steady):
    def run(self):
        if self.calls >= 1:
            os.kill(os.getpid(), signal.SIGSEGV)
        return super().run()


class Hangs(Steady):
    def run(self):
        time.sleep(60)
        return super().run()


class Raises(Steady):
    def run(self):
        raise ValueError("bad input for this peer")


def _missing(params):
    import a_package_that_is_not_installed  # noqa: F401


PEERS = {"steady": Steady, "crash": CrashesOnSecondRun, "hang": Hangs, "raises": Raises,
         "missing": _missing}
