"""Test helpers: a slow, independent NumPy reference of HDAO and small synthetic depth buffers."""
