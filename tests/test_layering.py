"""The bpy boundary and the owners of shared facts, checked on the source (AST) and on values.

* Nothing under ``facecore/`` imports ``bpy`` or the add-on package ``facecore_blender`` except the CLI commands
  that need Blender, and those import only the gateway ``facecore_blender.headless``, inside a function (lazily).
* The MPEG-4 facts have one owner, ``facecore.fap.table``: the other modules hold the same objects.
* Nothing under ``facecore/`` or ``blender_addon/`` imports the repository-only packages ``fdt``, ``groundtruth``,
  ``bench`` or ``tests`` (they are not installed).
* ``facecore.retarget.rotation`` uses ``facecore.track.pose``'s quaternion conversions; its head-frame Euler angles
  follow ``pose``'s conventions exactly.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
GATEWAY = "facecore_blender.headless"
GATEWAY_USERS = {"facecore/cli/avatar.py", "facecore/cli/demo.py", "facecore/cli/retarget.py"}


def _imports(tree: ast.AST):
    """(module name, line, at module level?) of every import in ``tree``."""
    out = []

    def visit(node, top):
        for child in ast.iter_child_nodes(node):
            inner = top and not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                out.extend((a.name, child.lineno, top) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                out.extend((f"{child.module}.{a.name}", child.lineno, top) for a in child.names)
            visit(child, inner)

    visit(tree, True)
    return out


def _blender_imports(src: str) -> list[tuple[str, int, bool]]:
    hits = []
    for name, line, top in _imports(ast.parse(src)):
        root = name.split(".")[0]
        if root in ("bpy", "mathutils", "bmesh", "facecore_blender", "blender_addon"):
            hits.append((name, line, top))
    return hits


def test_scan_finds_what_it_looks_for():
    """The scanner itself: each forbidden form is caught, a lazy gateway import is told apart from a top-level one."""
    src = ("import bpy\nfrom facecore_blender import pipeline\nimport json\n"
           "def f():\n    from facecore_blender import headless\n    import mathutils.geometry\n")
    assert _blender_imports(src) == [("bpy", 1, True), ("facecore_blender.pipeline", 2, True),
                                     ("facecore_blender.headless", 5, False), ("mathutils.geometry", 6, False)]


def test_facecore_reaches_blender_only_through_the_gateway():
    bad = []
    seen = set()
    for p in sorted((REPO / "facecore").rglob("*.py")):
        rel = p.relative_to(REPO).as_posix()
        for name, line, top in _blender_imports(p.read_text()):
            if rel in GATEWAY_USERS and name == GATEWAY and not top:
                seen.add(rel)
                continue
            bad.append(f"{rel}:{line}: imports {name}" + (" at module level" if top else ""))
    assert not bad, "facecore/ must reach Blender only through a lazy `from facecore_blender import headless`:\n" \
        + "\n".join(bad)
    assert seen == GATEWAY_USERS, f"these commands no longer use the gateway: {sorted(GATEWAY_USERS - seen)}"


def test_gateway_defines_what_the_commands_call():
    """Every ``headless.X`` the CLI uses is defined in blender_addon/headless.py (read without importing bpy)."""
    tree = ast.parse((REPO / "blender_addon" / "headless.py").read_text())
    defined = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    defined |= {t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets if isinstance(t, ast.Name)}
    used = set()
    for rel in GATEWAY_USERS:
        for node in ast.walk(ast.parse((REPO / rel).read_text())):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "headless":
                used.add(node.attr)
    assert used and used <= defined, f"used but not defined in the gateway: {sorted(used - defined)}"


REPO_ONLY = ("fdt", "groundtruth", "bench", "tests")  # repository folders the wheel and the extension do not ship


def test_shipped_code_never_imports_the_repository_only_folders():
    """``facecore/`` and ``blender_addon/`` run installed, without the build scripts, ground truth, benchmarks or
    tests beside them: no import (at any level) of those top-level packages."""
    bad = []
    for folder in ("facecore", "blender_addon"):
        for p in sorted((REPO / folder).rglob("*.py")):
            for name, line, _ in _imports(ast.parse(p.read_text())):
                if name.split(".")[0] in REPO_ONLY:
                    bad.append(f"{p.relative_to(REPO).as_posix()}:{line}: imports {name}")
    assert not bad, "\n".join(bad)
    assert [n for n, _, _ in _imports(ast.parse("from groundtruth import x\ndef f():\n    import fdt.source\n"))
            if n.split(".")[0] in REPO_ONLY] == ["groundtruth.x", "fdt.source"]


def test_mpeg4_facts_have_one_owner():
    from facecore import fdt
    from facecore.fap import clip, table
    from facecore.retarget import rotation
    from facecore.track import pose

    assert clip.N_FAPS is table.N_FAPS == 68
    assert fdt.AU_RAD is table.AU_RAD and rotation.AU_RAD is table.AU_RAD
    assert fdt.FAPU_DIVISOR is table.FAPU_DIVISOR == 1024.0
    assert rotation.R0_FRONTAL is pose.R0
    from facecore.retarget import mapping

    assert mapping.HEAD_FAPS is table.HEAD_ROTATION == (48, 49, 50)
    for n, (name, unit, bidir, direction, fp, rng) in fdt.FAP_TABLE.items():
        f = table.info(n)
        assert (name, unit, bidir) == (f.name, f.unit, f.bidirectional)
        assert direction == table.direction_vector(n)
        assert fp == f.fp or not f.fp, (n, fp, f.fp)  # the FDT only adds an anchor where the standard has none
        assert rng == fdt.FAP_RANGES[n]
    assert sorted(fdt.FAP_TABLE) == [f.number for f in table.FAPS if f.low_level]


def _random_rotations(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q


def test_retarget_quaternions_follow_pose_conventions():
    """``rotation``'s quaternion conversions are ``pose``'s, and a stack gives, per row, what one rotation gives:
    [w, x, y, z], w >= 0, the same matrix for a quaternion (unnormalised, w < 0 and every pivot branch of
    matrix -> quaternion included)."""
    from facecore.retarget import rotation as rot
    from facecore.track import pose

    assert rot.quat_to_matrix is pose.quat_to_matrix and rot.matrix_to_quat is pose.matrix_to_quat
    rng = np.random.default_rng(18)
    q = _random_rotations(rng, 400) * rng.uniform(0.5, 2.0, (400, 1))
    # rotations by nearly 180 degrees about each axis exercise the x, y and z pivots of matrix -> quaternion
    for axis in range(3):
        v = np.zeros((1, 4))
        v[0, 0], v[0, 1 + axis] = 0.05, 1.0
        q = np.vstack([q, v, -v])
    m = rot.quat_to_matrix(q)
    want_m = np.array([pose.quat_to_matrix(x) for x in q])
    np.testing.assert_allclose(m, want_m, rtol=0, atol=1e-15)
    got_q = rot.matrix_to_quat(want_m)
    want_q = np.array([pose.matrix_to_quat(x) for x in want_m])
    np.testing.assert_allclose(got_q, want_q, rtol=0, atol=1e-15)
    assert (got_q[:, 0] >= 0).all()
    np.testing.assert_allclose(pose.quat_to_matrix(got_q), want_m, rtol=0, atol=1e-14)
    np.testing.assert_allclose(rot.camera_to_head_rotation(q), pose.R0.T @ want_m, rtol=0, atol=1e-15)


def test_retarget_euler_follows_pose_conventions():
    """``rotation``'s head-frame Euler angles (radians, H = R0.T R) are ``pose``'s [pitch, yaw, roll] degrees of R."""
    from facecore.retarget import rotation as rot
    from facecore.track import pose

    rng = np.random.default_rng(5)
    deg = np.column_stack([rng.uniform(-170, 170, 300), rng.uniform(-89, 89, 300), rng.uniform(-170, 170, 300)])
    R = np.array([pose.euler_to_matrix(e) for e in deg])
    H = rot.euler_to_head_rotation(*np.radians(deg).T)
    np.testing.assert_allclose(rot.R0_FRONTAL @ H, R, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.degrees(rot.head_rotation_to_euler(H)),
                               np.array([pose.matrix_to_euler(r) for r in R]), rtol=0, atol=1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_mpeg4_signs_agree(sign):
    """A head pitched down (MPEG-4 +pitch) by pose is +pitch for rotation too, and the other way round."""
    from facecore.retarget import rotation as rot
    from facecore.track import pose

    for k in range(3):
        e = np.zeros(3)
        e[k] = sign * 20.0
        H = pose.R0.T @ pose.euler_to_matrix(e)
        np.testing.assert_allclose(np.degrees(rot.head_rotation_to_euler(H[None]))[0], e, atol=1e-12)
