"""Package discovery that pyproject.toml cannot express; everything else is in pyproject.toml.

The code packages are found as they are added (``semantic*``, ``fusion*``), and the top-level
``configs/`` folder with its subfolders is added as the package ``semantic.configs``
(pyproject.toml's ``[tool.setuptools.package-dir]`` maps it, ``package-data`` takes its YAML
files), so the wheel carries the worlds, the tune space and the default config.
"""

from setuptools import find_namespace_packages, setup

CONFIGS = [
    "semantic.configs",
    *(f"semantic.configs.{name}" for name in find_namespace_packages(where="configs")),
]

setup(packages=[*find_namespace_packages(include=["semantic*", "fusion*"]), *CONFIGS])
