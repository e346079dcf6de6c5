"""semfuse fusion back-end: estimator, sequence pipeline, metrics, recordings and the CLI."""

from semantic import __version__

__all__ = ["__version__"]
