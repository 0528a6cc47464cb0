"""Ground truth for the tests and benchmarks: data whose true values are known by construction.

Not part of the library (``facecore/`` never imports it, it is not installed) and not package data (``fdt/`` builds
that): the tests and benchmarks import it from the repository root.

    ``synthetic_head``  a synthetic deformable head and its 2D-3D observations at known poses and expressions
"""
