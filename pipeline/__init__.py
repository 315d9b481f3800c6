"""facelab's computational core: every stage, file format and device.

Nothing in this package imports Qt, pyqtgraph or pyvista (a test enforces it).
"""

__version__ = "0.1.0"
