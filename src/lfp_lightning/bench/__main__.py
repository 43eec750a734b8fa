"""``python -m lfp_lightning.bench ...``: ``lfp bench`` without the console script (e.g. on a GPU box)."""

import sys

from lfp_lightning.bench.cli import main

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
