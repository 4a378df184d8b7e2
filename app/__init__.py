"""uvbot: plan, execute and verify UV-C surface disinfection with a mobile manipulator."""

from app.lazy_imports import defer_open3d_plotly

__version__ = "0.1.0"

defer_open3d_plotly()  # Open3D's Plotly viewer (Dash, Plotly) loads when called, not with Open3D
