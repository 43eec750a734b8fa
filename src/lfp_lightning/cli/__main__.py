"""``python -m lfp_lightning.cli ...``: the ``lfp`` command without the console script (DDP workers, tests)."""

from lfp_lightning.cli import console_main

if __name__ == "__main__":
    console_main()
