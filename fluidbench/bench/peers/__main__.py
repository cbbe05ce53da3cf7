"""The child: ``python -m fluidbench.bench.peers MODULE TOOL PARAMS_JSON REPLY_FD``: builds
``MODULE.PEERS[TOOL](params)`` and answers the parent (see :mod:`.process`)."""

from __future__ import annotations

import importlib
import json
import sys

from fluidbench.bench.peers.process import Channel, serve


def main(argv: list[str]) -> None:
    module, tool, params, fd = argv[0], argv[1], json.loads(argv[2]), int(argv[3])
    family = importlib.import_module(module)
    serve(lambda: family.PEERS[tool](params), Channel(fd))


if __name__ == "__main__":
    main(sys.argv[1:])
