"""Open3D, imported once with its C++ log held to errors: its warnings and info lines would
otherwise reach the terminal beside the project's one-line errors."""

import open3d as o3d

o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

__all__ = ["o3d"]
