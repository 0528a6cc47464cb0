"""Ground truth for the tests and benchmarks: data whose true values are known by construction.

Not part of the library (``facecore/`` never imports it, it is not installed) and not package data (``fdt/`` builds
that): the tests and benchmarks import it from the repository root. See ``groundtruth/README.md``.

    ``rendered_clips``  clips of the head model rendered with known pose, expression and landmarks (cached)
    ``render_cycles``   the Cycles look of those clips (painted skin, eyes, lashes, lights)
    ``heldout``         test performers made of identity targets held out of the model's identity basis
    ``fap_truth``       true vs tracked FAP trajectories of a rendered clip
    ``synthetic_head``  a synthetic deformable head and its 2D-3D observations at known poses and expressions
    ``cachekey``        cache keys from what the generating code does, not from where it lives
"""
