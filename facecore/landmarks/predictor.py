"""dlib-compatible ERT shape predictor (Kazemi & Sullivan 2014) in NumPy.

``ShapePredictor.load()`` reads a dlib ``shape_predictor`` model (68-point iBUG model by default, any
number of points for user-trained models) and ``predict(image, box)`` returns the landmarks.

Coordinates: pixels in the image frame (origin at the centre of the top-left pixel, x right, y
down). Boxes are dlib's inclusive rectangles ``[left, top, right, bottom]``; the model's
normalised shape space maps (0, 0) to (left, top) and (1, 1) to (right, bottom), so the scale is
``right - left`` (= width - 1), exactly as dlib's ``unnormalizing_tform``.

Modes:

* ``"exact"``: dlib's integer output, bit for bit: the same float32 arithmetic in the same order
  (similarity transform in double cast to float32, pool pixels rounded with ``floor(v + 0.5)``,
  pixels outside the image read as 0, RGB intensity ``(r + g + b) // 3``, the trees of a cascade
  added one by one in float32), and the final points rounded with ``floor(v + 0.5)``. int64 array.
* ``"subpixel"``: the same cascade, but the final shape is returned unrounded as float64 pixels.

The implementation evaluates all trees of a cascade at once: every split's pixel difference is
computed in one gather, the leaf of each complete tree is a table lookup on its split bits (packed
into an integer with an exact float32 matrix product), and the leaf increments are added to the
shape strictly one by one in tree order in float32 (pairwise summation would flip roundings and
move points by pixels). Two in-order sums, each checked at import: a NumPy reduction along axis 0
of the C-ordered (trees, 2P) stack of the selected leaves (against ``np.add.accumulate``), and
SciPy's C++ CSR kernel ``csr_matvecs`` (the selected leaves are the unit-weight nonzeros of a
sparse row, added in stored order). One face (the tracker's case) uses the gather-then-reduce: the
leaf tables are far larger than the CPU caches and the gather's loads do not wait on each other,
unlike the kernel's load-add chain. Several faces at once use the kernel (no (trees, K, 2P) stack);
each falls back on the other where its check fails.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from .dlib_format import ModelFormatError, ShapeModel, load_model

__all__ = ["ShapePredictor", "default_model_path", "ModelFormatError", "MODEL_68_NAME"]

MODEL_68_NAME = "shape_predictor_68_face_landmarks.dat"


def default_model_path(name: str = MODEL_68_NAME) -> Path:
    """Locate a model file: ``$FACECORE_SHAPE_PREDICTOR``, then ``cache_dir("models")`` (where
    ``facecore.landmarks.download.fetch_model`` puts it), then the ``face_recognition_models`` package,
    then ``/usr/share/dlib/``. Raises ``FileNotFoundError`` naming every place tried."""
    from facecore.paths import cache_dir

    tried = []
    env = os.environ.get("FACECORE_SHAPE_PREDICTOR")
    if env:
        p = Path(env).expanduser()
        if p.is_file():
            return p
        tried.append(str(p))
    p = cache_dir("models") / name
    if p.is_file():
        return p
    tried.append(str(p))
    try:
        import importlib.util

        spec = importlib.util.find_spec("face_recognition_models")
        if spec is not None and spec.submodule_search_locations:
            for loc in spec.submodule_search_locations:
                p = Path(loc) / "models" / name
                if p.is_file():
                    return p
                tried.append(str(p))
    except (ImportError, ValueError):
        pass
    for base in ("/usr/share/dlib", "/usr/local/share/dlib"):
        p = Path(base) / name
        if p.is_file():
            return p
        tried.append(str(p))
    raise FileNotFoundError(
        f"dlib model {name} not found (tried: {', '.join(tried)}). Install the PyPI package "
        "face-recognition-models or Debian libdlib-data, or pass the file's path. Note: the iBUG "
        "300-W training data of the 68-point model excludes commercial use."
    )


def _sequential_reduce_ok() -> bool:
    """True if ``np.add.reduce(a, axis=0)`` on a C-ordered float32 stack sums rows in order."""
    a = np.zeros((501, 136), dtype=np.float32)
    a[0] = 1.0
    a[1:] = np.float32(2.0**-25)  # a quarter ulp of 1: each in-order add rounds back to 1
    a[1:, ::3] = np.float32(3.0 * 2.0**-25)
    ref = np.add.accumulate(a, axis=0)[-1]
    return bool(np.array_equal(np.add.reduce(a, axis=0), ref))


_REDUCE_OK = _sequential_reduce_ok()


def _load_csr_matvecs():
    """SciPy's C++ ``csr_matvecs`` kernel (``Y += A @ X`` for a CSR ``A`` and dense ``X``), which
    adds the selected rows of ``X`` into ``Y`` one by one in stored order, in float32: the
    sequential tree summation without gathering a (trees, 2P) stack first. Checked against the
    NumPy path on import; None if unavailable or not exactly sequential."""
    try:
        from scipy.sparse import _sparsetools
        fn = _sparsetools.csr_matvecs
    except (ImportError, AttributeError):  # pragma: no cover - depends on the SciPy build
        return None
    rng = np.random.default_rng(0)
    X = (rng.standard_normal((64, 136)) * 0.03).astype(np.float32)
    X[::7] *= np.float32(1e-4)
    cur = (rng.random(136) * 2).astype(np.float32)
    rows = rng.integers(0, 64, (2, 500)).astype(np.int32)
    ref = np.stack([np.add.accumulate(np.vstack([cur, X[r]]), axis=0)[-1] for r in rows])
    Y = np.array([cur, cur], dtype=np.float32)
    try:
        fn(2, 64, 136, np.array([0, 500, 1000], dtype=np.int32), rows.reshape(-1),
           np.ones(1000, dtype=np.float32), X.reshape(-1), Y.reshape(-1))
    except Exception:  # pragma: no cover
        return None
    return fn if np.array_equal(Y, ref) else None


_CSR_MATVECS = _load_csr_matvecs()

# ShapePredictor.load() instances by (file, size, mtime): predictors are immutable, share them
_INSTANCES: dict = {}


def _seq_sum0(stack: np.ndarray) -> np.ndarray:
    """Column sums of ``stack`` (rows, ...) in float32, adding the rows strictly in order."""
    if _REDUCE_OK:
        return np.add.reduce(stack, axis=0)
    return np.add.accumulate(stack, axis=0)[-1]


class _Cascade:
    """Per-cascade arrays laid out for vectorised evaluation."""

    __slots__ = ("T", "S", "F", "i12", "thr_floor", "leaves", "leaf_base", "anchor_xy", "dx", "dy",
                 "lut", "bitw", "depth", "leaves_flat", "ap", "ones")

    def __init__(self, model: ShapeModel, c: int):
        si = model.split_idx[c]
        T, S = model.split_thresh[c].shape
        P = model.num_points
        self.T, self.S = T, S
        self.F = model.anchor_idx[c].size
        self.i12 = np.ascontiguousarray(si.reshape(-1, 2).T, dtype=np.intp)  # (2, T*S)
        thr = model.split_thresh[c].reshape(-1).astype(np.float64)
        # pixel differences are integers in [-255, 255]: d > thr  <=>  d > floor(thr)
        self.thr_floor = np.clip(np.floor(thr), -512, 512).astype(np.int16)
        self.leaves = np.ascontiguousarray(model.leaf_values[c].reshape(T * (S + 1), 2 * P))
        self.leaves_flat = self.leaves.reshape(-1)
        self.leaf_base = np.arange(T, dtype=np.int32) * (S + 1)
        # CSR row pointers / unit weights for up to 4 faces (see _CSR_MATVECS)
        self.ap = [np.arange(k + 1, dtype=np.int32) * max(T - 1, 0) for k in range(5)]
        self.ones = np.ones(4 * max(T - 1, 0), dtype=np.float32)

        a = model.anchor_idx[c].astype(np.intp)
        self.anchor_xy = np.stack([2 * a, 2 * a + 1])  # (2, F) into the flat x0,y0,x1,... shape
        self.dx = np.ascontiguousarray(model.deltas[c][:, 0], dtype=np.float32)
        self.dy = np.ascontiguousarray(model.deltas[c][:, 1], dtype=np.float32)
        d = int(round(np.log2(S + 1))) if S > 0 else 0
        self.depth = d
        if S > 0 and (1 << d) - 1 == S and S <= 16:
            self.lut = _leaf_lut(d)  # one table per depth, shared by the cascades
            self.bitw = (2.0 ** np.arange(S)).astype(np.float32)
        else:
            self.bitw = None
            self.lut = None

    def csr_constants(self, K: int):
        """Row pointers and unit weights of the (K, T*(S+1)) selection matrix of trees 1..T-1."""
        if K < len(self.ap):
            return self.ap[K], self.ones[: K * (self.T - 1)]
        return (np.arange(K + 1, dtype=np.int32) * (self.T - 1),
                np.ones(K * (self.T - 1), dtype=np.float32))


@functools.lru_cache(maxsize=None)
def _leaf_lut(depth: int) -> np.ndarray:
    """Leaf index for every pattern of the 2**depth - 1 split bits of a complete tree.

    Bit j of the code is split j's outcome (1 = left, i.e. ``f[idx1] - f[idx2] > thresh``)."""
    S = (1 << depth) - 1
    codes = np.arange(1 << S, dtype=np.int64)
    node = np.zeros(codes.size, dtype=np.int64)
    for _ in range(depth):
        bit = (codes >> node) & 1
        node = 2 * node + 2 - bit
    leaf = (node - S).astype(np.int32)
    leaf.setflags(write=False)
    return leaf


def _as_intensity_image(image) -> tuple[np.ndarray, bool]:
    """Validate an image: (H, W) or (H, W, 1) grey or (H, W, 3) colour, uint8."""
    if not isinstance(image, np.ndarray):
        raise TypeError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise TypeError(f"image must be uint8 (grey or 3-channel colour), got dtype {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        colour = False
    elif image.ndim == 3 and image.shape[2] == 3:
        colour = True
    else:
        raise ValueError(f"image must be (H, W) grey or (H, W, 3) colour, got shape {image.shape}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"image is empty (shape {image.shape})")
    return np.ascontiguousarray(image), colour


def _as_boxes(boxes, shape) -> np.ndarray:
    b = np.asarray(boxes, dtype=np.float64)
    if b.ndim == 1:
        b = b[None]
    if b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"boxes must be [left, top, right, bottom] rows, got shape {b.shape}")
    if not np.isfinite(b).all():
        raise ValueError("box coordinates must be finite")
    H, W = shape[:2]
    for k, (l, t, r, bt) in enumerate(b):
        if not (r > l and bt > t):
            raise ValueError(f"box {k} [{l:g}, {t:g}, {r:g}, {bt:g}] is empty (need right > left "
                             "and bottom > top)")
        if r < 0 or bt < 0 or l > W - 1 or t > H - 1:
            raise ValueError(f"box {k} [{l:g}, {t:g}, {r:g}, {bt:g}] lies outside the {W}x{H} image")
    return b


class ShapePredictor:
    """A dlib ``shape_predictor`` evaluated with NumPy (see the module docstring).

    Thread-safe for concurrent ``predict`` calls (no mutable state after construction).
    """

    def __init__(self, model: ShapeModel, source: str | os.PathLike | None = None):
        self.model = model
        self.source = None if source is None else str(source)
        self.num_points = model.num_points
        init = model.initial_shape.astype(np.float32)
        self._init_flat = np.ascontiguousarray(init.reshape(-1))  # x0, y0, x1, y1, ...
        # similarity closed form: [a, b] = K @ shape (double); see _similarity
        s = init.astype(np.float64) - init.astype(np.float64).mean(axis=0)
        ss = float((s * s).sum())
        if ss == 0:
            raise ModelFormatError(self.source or "<model>", 0, "degenerate initial shape")
        K = np.empty((2, 2 * self.num_points))
        K[0, 0::2] = s[:, 0]
        K[0, 1::2] = s[:, 1]
        K[1, 0::2] = -s[:, 1]
        K[1, 1::2] = s[:, 0]
        self._K = K / ss
        # columns give a, -b, b, a of M = [[a, -b], [b, a]] directly (exact sign/copy of K's rows)
        self._K4 = np.ascontiguousarray(np.stack([K[0], -K[1], K[1], K[0]], axis=1) / ss)
        self._init64 = init.astype(np.float64)
        self._init_mean = self._init64.mean(axis=0)
        self._cascades = [_Cascade(model, c) for c in range(model.num_cascades)]
        self._lut_everywhere = all(c.lut is not None and c.T > 1 for c in self._cascades)

    # ------------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike | None = None, cache: bool = True) -> "ShapePredictor":
        """Load a model: ``path`` if given, else :func:`default_model_path`.

        The first load parses the dlib file (a few seconds for the 100 MB 68-point model) and
        caches it under ``facecore.paths.cache_dir("landmarks")``, which later loads read instead, and
        within one process the same (unchanged) file returns the same, immutable instance.
        Raises ``FileNotFoundError`` or :class:`ModelFormatError`.
        """
        p = Path(path) if path is not None else default_model_path()
        try:
            st = p.stat()
            key = (str(p.resolve()), st.st_size, st.st_mtime_ns, cls)
        except OSError:
            key = None
        if key is not None and key in _INSTANCES:
            return _INSTANCES[key]
        inst = cls(load_model(p, cache=cache), source=p)
        if key is not None:
            _INSTANCES[key] = inst
        return inst

    # ------------------------------------------------------------------------------------
    def predict(self, image: np.ndarray, box, mode: str = "exact") -> np.ndarray:
        """Landmarks of the face in ``box``.

        Args:
            image: uint8 array, (H, W) grey or (H, W, 3) colour (RGB or BGR: the intensity is the
                channel mean either way).
            box: ``[left, top, right, bottom]``, inclusive, pixels (dlib's rectangle).
            mode: ``"exact"`` (int64, dlib's output bit for bit) or ``"subpixel"`` (float64).
        Returns:
            (P, 2) array of ``[x, y]`` pixels in the image frame.
        """
        return self.predict_many(image, [box], mode=mode)[0]

    def predict_many(self, image: np.ndarray, boxes, mode: str = "exact") -> np.ndarray:
        """Landmarks of several faces of one image, evaluated together. Returns (K, P, 2)."""
        img, colour = _as_intensity_image(image)
        b = _as_boxes(boxes, img.shape)
        K = b.shape[0]
        start = np.broadcast_to(self._init_flat, (K, self._init_flat.size)).astype(np.float32)
        shape = self._run(img, colour, b, start)
        return self._to_image(shape, b, mode)

    def predict_from_shape(self, image: np.ndarray, shape, mode: str = "subpixel",
                           return_box: bool = False, first_stage: int = 0):
        """Run the cascade starting from a given shape instead of the model's mean shape.

        The box is derived from ``shape``: square, with side (= ``right - left``) equal to the
        scale of the least-squares similarity transform from the model's initial shape to
        ``shape``, and placed so that the initial shape's centroid maps to ``shape``'s centroid.
        ``shape`` expressed in that box's normalised coordinates replaces the initial shape; the
        cascade then runs exactly as :meth:`predict` (same arithmetic and rounding rules).

        Args:
            image: as in :meth:`predict`.
            shape: (P, 2) or (K, P, 2) float ``[x, y]`` pixels, image frame (e.g. the tracker's
                projected model landmarks or the previous frame's result).
            mode: ``"subpixel"`` (default, float64) or ``"exact"`` (int64, rounded).
            return_box: also return the derived (K, 4) or (4,) float64 boxes.
            first_stage: run the cascade from this stage on (0 = all of it); a start already close to the
                face can skip the coarse first stages.
        Returns:
            (P, 2) or (K, P, 2) landmarks in pixels (and the boxes if ``return_box``).
        """
        img, colour = _as_intensity_image(image)
        s = np.asarray(shape, dtype=np.float64)
        single = s.ndim == 2
        if single:
            s = s[None]
        P = self.num_points
        if s.ndim != 3 or s.shape[1:] != (P, 2):
            raise ValueError(f"shape must be ({P}, 2) or (K, {P}, 2), got {np.shape(shape)}")
        if not np.isfinite(s).all():
            raise ValueError("shape contains non-finite coordinates")
        boxes = self.box_from_shape(s)
        b = _as_boxes(boxes, img.shape)
        side = (b[:, 2] - b[:, 0])[:, None, None]
        norm = (s - b[:, None, :2]) / side
        start = np.ascontiguousarray(norm.reshape(s.shape[0], 2 * P), dtype=np.float32)
        if not 0 <= int(first_stage) < len(self._cascades):
            raise ValueError(f"first_stage must be in 0..{len(self._cascades) - 1}, got {first_stage}")
        out = self._to_image(self._run(img, colour, b, start, int(first_stage)), b, mode)
        if single:
            out, b = out[0], b[0]
        return (out, b) if return_box else out

    def box_from_shape(self, shape) -> np.ndarray:
        """The box :meth:`predict_from_shape` uses for ``shape`` ((P, 2) or (K, P, 2) pixels).

        Returns (4,) or (K, 4) float64 ``[left, top, right, bottom]`` (square, inclusive; values
        within 1e-9 relative of an integer are snapped to it)."""
        s = np.asarray(shape, dtype=np.float64)
        single = s.ndim == 2
        if single:
            s = s[None]
        flat = s.reshape(s.shape[0], -1)
        ab = flat @ self._K.T  # (K, 2): a, b of the similarity initial -> shape
        scale = np.hypot(ab[:, 0], ab[:, 1])
        if (scale <= 1e-6).any() or not np.isfinite(scale).all():
            raise ValueError("shape is degenerate (all points coincide)")
        c = s.mean(axis=1)
        tl = c - scale[:, None] * self._init_mean[None, :]
        boxes = np.concatenate([tl, tl + scale[:, None]], axis=1)
        # snap values within rounding noise of an integer, so that a shape placed exactly in an
        # integer box (e.g. the mean shape) gives back that box and predict()'s exact result
        near = np.round(boxes)
        snap = np.abs(boxes - near) <= 1e-9 * np.maximum(1.0, np.abs(boxes))
        boxes = np.where(snap, near, boxes)
        return boxes[0] if single else boxes

    # ------------------------------------------------------------------------------------
    def _to_image(self, shape: np.ndarray, b: np.ndarray, mode: str) -> np.ndarray:
        K = shape.shape[0]
        sh = shape.reshape(K, -1, 2).astype(np.float64)
        scale = np.stack([b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]], axis=1)[:, None, :]
        pts = sh * scale + b[:, None, :2]
        if mode == "exact":
            return np.floor(pts + 0.5).astype(np.int64)
        if mode == "subpixel":
            return pts
        raise ValueError(f"mode must be 'exact' or 'subpixel', got {mode!r}")

    def _similarity(self, cur: np.ndarray) -> np.ndarray:
        """(K, 2, 2) float32 similarity matrices from the initial shape to ``cur`` (K, 2P).

        Computed in double (closed form of Umeyama's solution in 2-D, which is always a rotation
        times a scale) and cast to float32, as dlib casts its double transform."""
        m = cur.astype(np.float64) @ self._K4  # (K, 4): a, -b, b, a
        return m.astype(np.float32).reshape(-1, 2, 2)

    def _run(self, img: np.ndarray, colour: bool, b: np.ndarray, cur: np.ndarray, first: int = 0) -> np.ndarray:
        """The cascade for K faces from stage ``first`` on; ``cur`` (K, 2P) float32 normalised start shapes."""
        if cur.shape[0] == 1 and (_REDUCE_OK or _CSR_MATVECS is not None) and self._lut_everywhere:
            return self._run1(img, colour, b[0], cur[0], first)[None]
        H, W = img.shape[:2]
        K = cur.shape[0]
        flat = img.reshape(-1, 3) if colour else img.reshape(-1)
        scale = np.stack([b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]], axis=1)[:, :, None]  # (K,2,1)
        # x_img + 0.5 = scale * x + (offset + 0.5): exact in double for integer boxes
        offset = b[:, :2, None] + 0.5
        limits = np.array([W, H], dtype=np.uint64)[None, :, None]
        cur = np.array(cur, dtype=np.float32, order="C")
        for cas in self._cascades[first:]:
            M = self._similarity(cur)  # (K, 2, 2) float32
            # pool pixels in normalised space, float32, dlib's order of operations
            p = M[:, :, 0:1] * cas.dx
            p += M[:, :, 1:2] * cas.dy
            p += cur.take(cas.anchor_xy, axis=1)  # (K, 2, F)
            # to the image in double, then dlib's float->int point conversion floor(v + 0.5)
            q = np.multiply(p, scale)  # float32 * float64 -> float64, exact for integer boxes
            q += offset
            np.floor(q, out=q)
            qi = q.astype(np.intp)
            # inside the image iff 0 <= x < W and 0 <= y < H (negatives wrap to huge unsigned)
            inside = (qi.view(np.uintp) < limits).all(axis=1)  # (K, F)
            idx = qi[:, 1] * W
            idx += qi[:, 0]
            idx *= inside
            if colour:
                px = flat.take(idx, axis=0).astype(np.int32)  # (K, F, 3)
                feat = (px.sum(axis=2) // 3) * inside
            else:
                feat = flat.take(idx) * inside
            feat = feat.astype(np.int16)
            # all splits of all trees: go left where f[idx1] - f[idx2] > thresh; the intensities
            # are integers, so this is exactly f[idx1] - f[idx2] > floor(thresh), in int16
            fp = feat.take(cas.i12, axis=1)  # (K, 2, T*S)
            bits = (fp[:, 0] - fp[:, 1]) > cas.thr_floor  # (K, T*S)
            T, S = cas.T, cas.S
            if cas.lut is not None:
                code = bits.reshape(K * T, S).astype(np.float32) @ cas.bitw  # exact integers
                leaf = cas.lut.take(code.astype(np.intp))
            else:
                leaf = self._traverse(bits.reshape(K, T, S), cas).reshape(-1)
            rows = (cas.leaf_base + leaf.reshape(K, T)).astype(np.int32, copy=False)  # (K, T)
            if _CSR_MATVECS is not None and T > 1:
                # cur + leaf_0, then the other leaves added one by one in tree order (in C++)
                nxt = cur + cas.leaves.take(rows[:, 0], axis=0)
                ap, ones = cas.csr_constants(K)
                _CSR_MATVECS(K, cas.leaves.shape[0], nxt.shape[1], ap, rows[:, 1:].reshape(-1),
                             ones, cas.leaves_flat, nxt.reshape(-1))
                cur = nxt
            else:
                stack = cas.leaves.take(rows.T, axis=0)  # (T, K, 2P) float32
                stack[0] += cur  # cur + leaf_0 (float addition is commutative)
                cur = _seq_sum0(stack)  # ((cur + leaf_0) + leaf_1) + ... in order
        return cur

    def _run1(self, img: np.ndarray, colour: bool, box: np.ndarray, cur: np.ndarray, first: int = 0) -> np.ndarray:
        """:meth:`_run` for one face with 1-D arrays (fewer, cheaper NumPy calls; same
        arithmetic in the same order, so the same result bit for bit)."""
        H, W = img.shape[:2]
        flat = img.reshape(-1, 3) if colour else img.reshape(-1)
        # both image axes at once, rows x and y: box scale, offset (+ 0.5 for floor(v + 0.5)), limits
        scale = np.array([[float(box[2] - box[0])], [float(box[3] - box[1])]])
        off = np.array([[float(box[0]) + 0.5], [float(box[1]) + 0.5]])
        lim = np.array([[W], [H]], dtype=np.uintp)
        K4 = self._K4
        cur = np.array(cur, dtype=np.float32)
        for cas in self._cascades[first:]:
            M = (cur.astype(np.float64) @ K4).astype(np.float32).reshape(2, 2)  # [[m00, m01], [m10, m11]]
            p = M[:, :1] * cas.dx  # (2, F): m00 dx + m01 dy, m10 dx + m11 dy (float32, in this order)
            p += M[:, 1:] * cas.dy
            p += cur.take(cas.anchor_xy)
            q = np.multiply(p, scale)  # float64, exact: float32 times an integer width
            q += off
            np.floor(q, out=q)
            qi = q.astype(np.intp)
            inside = (qi.view(np.uintp) < lim).all(axis=0)
            idx = qi[1] * W
            idx += qi[0]
            idx *= inside
            if colour:
                feat = (flat.take(idx, axis=0).astype(np.int32).sum(axis=1) // 3) * inside
            else:
                feat = flat.take(idx) * inside
            fp = feat.astype(np.int16).take(cas.i12)
            bits = (fp[0] - fp[1]) > cas.thr_floor
            code = bits.reshape(cas.T, cas.S).astype(np.float32) @ cas.bitw
            rows = cas.leaf_base + cas.lut.take(code.astype(np.intp))
            if _REDUCE_OK:
                # gather the selected leaves first, then add them in tree order: the row gather has all its
                # loads independent (the leaf tables are far larger than the caches), unlike the kernel's
                # load-add chain
                stack = cas.leaves.take(rows, axis=0)  # (T, 2P) float32, C order
                stack[0] += cur  # cur + leaf_0 (float addition is commutative)
                cur = np.add.reduce(stack, axis=0)  # ((cur + leaf_0) + leaf_1) + ... in order
            else:
                nxt = cur + cas.leaves[rows[0]]
                _CSR_MATVECS(1, cas.leaves.shape[0], nxt.size, cas.ap[1], rows[1:],
                             cas.ones[: cas.T - 1], cas.leaves_flat, nxt)
                cur = nxt
        return cur

    @staticmethod
    def _traverse(bits: np.ndarray, cas: _Cascade) -> np.ndarray:
        """Leaf index per (face, tree) for trees of any size (breadth-first node numbering)."""
        K, T, S = bits.shape
        node = np.zeros((K, T), dtype=np.intp)
        kk = np.arange(K)[:, None]
        tt = np.arange(T)[None, :]
        active = node < S
        while active.any():
            nb = np.where(active, node, 0)
            go_left = bits[kk, tt, nb]
            node = np.where(active, 2 * node + 2 - go_left, node)
            active = node < S
        return node - S
