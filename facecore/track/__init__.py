"""Deformable 3D face tracking (rigid 6-DOF head pose + non-rigid shape) from monocular video.

Module map, in pipeline order (one stage per file; the per-frame order is in ``tracker``'s docstring):

Driver and output
    ``driver``      the clip driver: a video file -> ``Track`` (``track_video``), overlay video, face-count summary
    ``tracker``     the streaming tracker: ``Tracker.process(frame) -> FrameResult``; initialisation, tracking,
                    recovery, and the order of the stages below
    ``trackfile``   the track file (``TRACK.npz`` / JSON) the tracker writes and the FAP stage reads
    ``overlay``     overlay drawing (projected mesh, features, status)

Geometry
    ``camera``      pinhole camera (focal length from the field of view, projection)
    ``pose``        rotation conventions (Euler, quaternion; owner of ``R0``), projection, robust LM pose refinement
    ``posit``       pose without a prior: POSIT and ``solve_pnp`` (initialisation, RANSAC hypotheses)
    ``robust``      the truncated rho and the resolution-independent residual unit
    ``deformable``  the head model as the tracker sees it: shape bases, surface points, pose-dependent jaw outline
    ``meshmap``     mesh map: per-pixel nearest visible triangle at a pose

Features (correspondences)
    ``semantic``    semantic features: the 68 landmarks located from the model projected at the pose
    ``silhouette``  silhouette features: mesh-map contour matched to image edges along its normals
    ``interest``    interest points: corners on the face, pyramidal LK, back-projection onto the mesh
    ``keyframes``   key-frames against drift: the bounded pool whose interest points are matched too

Estimation
    ``ransac``      robust initial pose: random 4-point POSIT hypotheses and candidates, truncated-rho score
    ``fit``         hierarchical fit of one frame: pose given shape, shape given pose, iterated
    ``shape``       shape given pose: the linear system and its robust, progressively rejecting solution
    ``lids``        each eye's opening re-solved from the gap of its own lid landmarks, after the fit
    ``gaze``        each eyeball's yaw and pitch from the iris between the lids, after the fit (FAPs 23-26)
    ``priors``      per-unit expression priors from what a monocular camera can observe
    ``identity``    identity over several frames (constant memory)
    ``lmoffset``    per-performer landmark offsets, estimated after the identity is fixed

Per-frame results
    ``confidence``  confidence ``exp(-mean rho)`` and its adjustments (image support, texture, flip)
    ``smoothing``   causal One-Euro smoothing of the reported pose and expression
"""
