"""MPEG-4 facial animation parameters: estimation, filtering, files and ARKit mapping.

Pipeline (``facecore fap TRACK.npz -o CLIP.fap``, :func:`facecore.fap.estimate.estimate`):

1. :mod:`~facecore.fap.neutral`: neutral frames (the resting face once the tracker has fixed the
   identity / first well-tracked / a user range / automatic), the identity shape S_id and the FAPUs
   measured on it (mm, head frame).
2. :mod:`~facecore.fap.estimate`: per frame dS = S - S_id from the expression coefficients and the
   FAPs by bounded least squares on the FDT (:mod:`~facecore.fap.solver`); head rotation FAPs 48-50
   relative to the neutral pose.
3. :mod:`~facecore.fap.filter`: untrusted frames interpolated, One-Euro smoothing, per-channel
   gain / offset / dead zone.
4. :mod:`~facecore.fap.fapfile`: .fap (MPEG-4 text format), CSV and JSON; :mod:`~facecore.fap.arkit`:
   ARKit-52 weights and name spellings; :mod:`~facecore.fap.plot`: a PNG of the main curves.

:mod:`~facecore.fap.table` is the static FAP table and owns the MPEG-4 facts (numbers, names, units, directions,
``N_FAPS``, ``AU_RAD``, ``FAPU_DIVISOR``);
:class:`~facecore.fap.clip.FapClip` the in-memory clip every stage exchanges;
:mod:`~facecore.fap.synthetic` a synthetic FDT-shaped face with known ground truth: the stand-in of
``facecore avatar --synthetic`` (so it ships with the library) and test data.
"""
