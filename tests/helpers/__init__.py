"""Test helpers: a slow, independent NumPy reference of HDAO (`reference`), small synthetic depth
buffers and their encodings (`scenes`), the exactness cases (`cases`), the shared comparisons and
tolerances (`compare`), the plain-autodiff kernel the fast paths are checked against (`plain`), and
what the module tests share (`modules`)."""
