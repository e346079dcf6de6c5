"""semfuse semantic front-end: sequences in, object graphs and pose measurements out."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("semfuse")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"
