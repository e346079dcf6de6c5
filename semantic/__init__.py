"""semfuse semantic front-end: sequences in, object graphs and pose measurements out."""

import os
from importlib.metadata import PackageNotFoundError, version

# Open3D greets a Jupyter kernel with a banner and starts its WebRTC visualizer at import; we
# draw nothing with it (a user's own setting wins).
os.environ.setdefault("OPEN3D_DISABLE_WEB_VISUALIZER", "true")

try:
    __version__ = version("semfuse")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"
