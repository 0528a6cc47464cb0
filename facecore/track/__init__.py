"""Deformable 3D face tracking (rigid 6-DOF head pose + non-rigid shape) from monocular video."""
