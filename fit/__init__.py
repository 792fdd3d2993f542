"""hdao-diff's fitting application: Mitsuba ground truth, EXR storage, the per-scene fits and
their hand-off (constants, shaders).

Submodules are imported on demand (``fit.scenes``, ``fit.groundtruth``, ``fit.exr``,
``fit.cli``); importing ``fit`` itself loads neither Mitsuba nor OpenEXR. Rendering goes through
``fit._mitsuba.mitsuba()``, which points Dr.Jit at a usable libLLVM before Mitsuba loads.
"""
