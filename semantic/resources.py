"""The configuration files shipped inside the package: the world files, the tune search space
and the default config.

They live in the repository's top-level ``configs/`` folder, where users see them, which
pyproject.toml maps to the package ``semantic.configs``: a wheel carries them, an editable
install reads the checkout's files. Everything that locates a shipped config goes through
:func:`shipped` or :func:`config_path`, never through a path built from ``__file__``.
"""

from __future__ import annotations

import atexit
from contextlib import ExitStack
from importlib.resources import as_file, files
from importlib.resources.abc import Traversable
from pathlib import Path

PACKAGE = "semantic.configs"

# Real paths handed out by config_path: in a zipped install these are temporary copies that
# must outlive the call, so they are removed at exit (the pattern importlib.resources documents).
_copies = ExitStack()
atexit.register(_copies.close)


def shipped(*parts: str) -> Traversable:
    """A shipped config file or folder, e.g. ``shipped("worlds", "office.yaml")``."""
    resource = files(PACKAGE)
    for part in parts:
        resource = resource / part
    return resource


def config_path(*parts: str) -> Path:
    """A real filesystem path of a shipped config file, for readers that need one.

    In a regular or editable install this is the file itself (in a checkout, the repository's
    ``configs/`` file); in a zipped install a temporary copy valid until the process exits.
    A file that does not exist gives its would-be path (where the package is on disk).
    """
    resource = shipped(*parts)
    if isinstance(resource, Path):
        return resource
    if not resource.is_file():
        return Path(str(resource))
    return _copies.enter_context(as_file(resource))


def shipped_names(*folder: str, suffix: str = ".yaml") -> list[str]:
    """The names (without ``suffix``) of the shipped files in ``folder``, sorted."""
    directory = shipped(*folder)
    if not directory.is_dir():
        return []
    return sorted(
        p.name.removesuffix(suffix)
        for p in directory.iterdir()
        if p.is_file() and p.name.endswith(suffix)
    )
