"""twoview: learned, outlier-robust two-view geometry (fundamental / essential matrices).

Layers, one-way: ``ops`` (pure tensor math) <- ``geometry`` <- ``models`` <- ``lit``.
"""

__version__ = "0.1.0"
