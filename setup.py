"""Package list for setuptools: src/ plus callbacks/ shipped as ``lfp_lightning.callbacks``."""

from setuptools import find_packages, setup

setup(
    package_dir={"": "src", "lfp_lightning.callbacks": "callbacks"},
    packages=[*find_packages("src"), "lfp_lightning.callbacks"],
)
