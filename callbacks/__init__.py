"""Lightning callbacks of lfp-lightning, importable as ``lfp_lightning.callbacks``."""

__all__: list[str] = []
