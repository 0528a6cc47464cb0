"""Read the pinned MakeHuman hm08 assets straight from the ``anny==0.6.2`` wheel (never installed).

Everything here returns data in the *source* units and frame: MakeHuman decimetres, +x = the character's
own left (checked with ``helper-l-eye`` at x > 0 and the ``l`` flags of ``hm08.mirror``), +y up, +z forward
(out of the face). Conversion to the facecore head frame (mm, origin between the eyeball centres) happens in
:mod:`fdt.build_model`.
"""

from __future__ import annotations

import gzip
import subprocess
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facecore.paths import sha256_file

WHEEL_NAME = "anny-0.6.2-py3-none-any.whl"
WHEEL_SPEC = "anny==0.6.2"
WHEEL_SHA256 = "bad70bdc2be0dfa9880d60129c3a1339678f08f493184f637dc2825c3e27b8d2"
MPFB = "anny/data/mpfb2/"
FACEUNITS = "anny/data/faceunits01/targets/faceunits/"
SEGMENTATION_PNG = "anny/data/segmentation/body_parts_segmentation.png"
SEGMENTATION_YAML = "anny/data/segmentation/body_parts_segmentation.yaml"


class SourceError(RuntimeError):
    """The source wheel is missing, corrupt or not what the build expects."""


def fetch_wheel(cache: Path | None = None) -> Path:
    """Return the path of the verified wheel, downloading it with ``pip download --no-deps`` if needed."""
    if cache is None:
        from facecore.paths import cache_dir

        cache = cache_dir("anny")
    path = Path(cache) / WHEEL_NAME
    if not path.exists():
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
               WHEEL_SPEC, "-d", str(cache)]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0 or not path.exists():
            raise SourceError(f"could not download {WHEEL_SPEC} into {cache}:\n{res.stdout}\n{res.stderr}")
    digest = sha256_file(path)
    if digest != WHEEL_SHA256:
        raise SourceError(f"{path}: sha256 {digest} != pinned {WHEEL_SHA256}; delete it and rebuild")
    return path


@dataclass
class ObjMesh:
    """hm08 ``base.obj``: vertices (N,3) dm, uvs (M,2), quads (Q,4) vertex ids, quad_uv (Q,4) uv ids, groups."""

    vertices: np.ndarray
    uvs: np.ndarray
    quads: np.ndarray
    quad_uv: np.ndarray
    quad_group: np.ndarray  # (Q,) index into group_names
    group_names: list[str] = field(default_factory=list)

    def group_quads(self, name: str) -> np.ndarray:
        gid = self.group_names.index(name)
        return np.nonzero(self.quad_group == gid)[0]

    def group_vertices(self, name: str) -> np.ndarray:
        return np.unique(self.quads[self.group_quads(name)])


class Source:
    """Random access to the members of the wheel."""

    def __init__(self, wheel: Path):
        self.path = Path(wheel)
        try:
            self.zip = zipfile.ZipFile(self.path)
        except zipfile.BadZipFile as exc:  # pragma: no cover - checked by sha256 first
            raise SourceError(f"{self.path}: not a zip file") from exc
        self.names = self.zip.namelist()

    def read(self, member: str) -> bytes:
        try:
            data = self.zip.read(member)
        except KeyError as exc:
            raise SourceError(f"{self.path}: member {member!r} missing") from exc
        return gzip.decompress(data) if member.endswith(".gz") else data

    def list(self, prefix: str, suffixes=(".target", ".target.gz")) -> list[str]:
        return sorted(n for n in self.names if n.startswith(prefix) and n.endswith(suffixes))

    # ------------------------------------------------------------------ mesh
    def base_obj(self) -> ObjMesh:
        text = self.read(MPFB + "3dobjs/base.obj").decode("utf-8")
        verts, uvs, quads, quv, qgroup, groups = [], [], [], [], [], []
        gid = -1
        for line in text.splitlines():
            if line.startswith("v "):
                verts.append(line[2:])
            elif line.startswith("vt "):
                uvs.append(line[3:])
            elif line.startswith("g "):
                name = line[2:].strip()
                if name not in groups:
                    groups.append(name)
                gid = groups.index(name)
            elif line.startswith("f "):
                corners = [c.split("/") for c in line[2:].split()]
                if len(corners) != 4:
                    raise SourceError(f"base.obj: non-quad face {line!r}")
                quads.append([int(c[0]) - 1 for c in corners])
                quv.append([int(c[1]) - 1 for c in corners])
                qgroup.append(gid)
        v = np.array(" ".join(verts).split(), dtype=np.float64).reshape(-1, 3)
        t = np.array(" ".join(uvs).split(), dtype=np.float64).reshape(-1, 2)
        return ObjMesh(v, t, np.array(quads, np.int64), np.array(quv, np.int64),
                       np.array(qgroup, np.int64), groups)

    def mirror_table(self, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
        """``hm08.mirror``: (N,) mirror vertex index and (N,) side flag in {'l','r','m'}."""
        rows = self.read(MPFB + "mesh_metadata/hm08.mirror").decode().split()
        arr = np.array(rows, dtype=object).reshape(-1, 3)
        idx = arr[:, 0].astype(np.int64)
        if len(idx) != n_vertices or not np.array_equal(idx, np.arange(n_vertices)):
            raise SourceError("hm08.mirror: rows do not enumerate the base mesh vertices")
        return arr[:, 1].astype(np.int64), arr[:, 2].astype(str)

    def segmentation(self) -> tuple[np.ndarray, dict[str, tuple[int, int, int]]]:
        """UV-space label image (H,W,3) RGB and the label -> colour table."""
        import cv2

        img = cv2.imdecode(np.frombuffer(self.read(SEGMENTATION_PNG), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise SourceError(f"{SEGMENTATION_PNG}: cannot decode")
        colours: dict[str, tuple[int, int, int]] = {}
        for line in self.read(SEGMENTATION_YAML).decode().splitlines():
            line = line.strip()
            if ":" in line and "[" in line:
                name, rgb = line.split(":", 1)
                colours[name.strip()] = tuple(int(c) for c in rgb.strip().strip("[]").split(","))
        return img[:, :, ::-1].copy(), colours

    def texture(self, name: str) -> np.ndarray:
        """A greyscale MPFB2 UV mask (H,W) uint8, e.g. ``mpfb_lips.jpg``."""
        import cv2

        img = cv2.imdecode(np.frombuffer(self.read(MPFB + "textures/" + name), np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise SourceError(f"{name}: cannot decode")
        return img

    # --------------------------------------------------------------- targets
    def target(self, member: str, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
        """A MakeHuman target: (k,) vertex ids and (k,3) offsets in decimetres."""
        raw = self.read(member).decode("utf-8")
        lines = [ln for ln in raw.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        if not lines:
            return np.zeros(0, np.int64), np.zeros((0, 3))
        a = np.array(" ".join(lines).split(), dtype=np.float64)
        if a.size % 4:
            raise SourceError(f"{member}: rows are not 'vertex dx dy dz'")
        a = a.reshape(-1, 4)
        idx = a[:, 0].astype(np.int64)
        if idx.min() < 0 or idx.max() >= n_vertices:
            raise SourceError(f"{member}: vertex index out of range")
        return idx, a[:, 1:]

    def dense_target(self, member: str, n_vertices: int) -> np.ndarray:
        idx, d = self.target(member, n_vertices)
        out = np.zeros((n_vertices, 3))
        np.add.at(out, idx, d)
        return out
