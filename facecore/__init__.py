"""facecore: performance-driven facial animation.

Tracks a face in 3D from ordinary video (rigid 6-DOF head pose plus non-rigid deformation of a
deformable head model), converts the deformation into MPEG-4 facial animation parameters (FAPs)
and hands them to Blender (see ``blender_addon/``). This package never imports ``bpy``.
"""

__version__ = "0.1.0"
