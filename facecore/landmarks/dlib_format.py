"""Reader for dlib's binary serialisation of ``shape_predictor`` models (``*.dat``).

The byte format (dlib ``serialize.h``; facts in ``shared/reference/dlib_shape_predictor.md``):

* every item is an integer *token*: one control byte (bit 0x80 = negative, low nibble = payload
  byte count 1..8, bits 0x70 reserved and 0) followed by the absolute value, little endian;
* a float is two tokens, mantissa then exponent, value = ``ldexp(float(mantissa), exponent)``;
* ``std::vector``: its size (one unsigned token) then the elements; ``dlib::matrix``: ``-nr``, ``-nc``
  then the elements row by row; a 2-D point: x then y.

A ``shape_predictor`` (version 1) is ``int version; matrix<float,0,1> initial_shape;
vector<vector<regression_tree>> forests; vector<vector<unsigned long>> anchor_idx;
vector<vector<vector<float,2>>> deltas`` with ``regression_tree = {vector<split_feature> splits;
vector<matrix<float,0,1>> leaf_values}`` and ``split_feature = {unsigned long idx1, idx2; float thresh}``.

Parsing is vectorised: the only sequential part of the format is finding where each token starts
(each token's length is in its own first byte). :func:`token_starts` follows that chain with a few
thousand "walkers" started at fixed byte offsets and stepped together in NumPy; walkers that start
in the middle of a token quickly fall into step with the true chain (two walks over the same bytes
merge as soon as they land on a common byte), and every merge is verified against the previous,
already-verified walker, so the result is exact, never a guess (a region where no merge is found is
walked sequentially). Token values are then decoded in bulk, and the model layout is checked token
by token (control bytes, signs, byte counts, vector sizes, matrix shapes, index ranges, finite
floats). Any violation raises :class:`ModelFormatError` naming the file, the byte offset and what
was expected. Trailing bytes after the model are an error too.

The parsed model is a :class:`ShapeModel`; :func:`load_model` caches it as an uncompressed ``.npz``
under ``facecore.paths.cache_dir("landmarks")``, keyed by the SHA-256 of the source file.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "ModelFormatError",
    "ShapeModel",
    "parse_model",
    "parse_model_bytes",
    "load_model",
    "token_starts",
    "file_sha256",
    "serialize_model",
]

CACHE_FORMAT = 2  # bump when the .npz layout changes

# float_details special exponents (dlib/float_details.h)
_EXP_INF, _EXP_NINF, _EXP_NAN = 32000, 32001, 32002


class ModelFormatError(ValueError):
    """A model file is corrupt, truncated, or not a dlib ``shape_predictor``.

    ``path`` is the file, ``offset`` the byte offset (from the start of the file) where the problem
    was found, ``what`` a description of what was expected there.
    """

    def __init__(self, path, offset: int, what: str):
        self.path = str(path)
        self.offset = int(offset)
        self.what = what
        super().__init__(f"{self.path}: invalid dlib shape_predictor at byte {self.offset}: {what}")


@dataclass(frozen=True)
class ShapeModel:
    """A parsed ERT (ensemble of regression trees) shape predictor, all arrays read-only.

    Coordinates are box-normalised: (0, 0) is the box's top-left corner, (1, 1) its bottom-right
    corner (dlib's ``unnormalizing_tform``). ``P`` landmarks, ``C`` cascades; in cascade ``c``:
    ``T_c`` trees with ``S_c`` splits and ``S_c + 1`` leaves each (complete binary trees stored
    breadth first), a feature pool of ``F_c`` pixels.

    Attributes:
        initial_shape: (P, 2) float32, the mean shape in box-normalised coordinates.
        split_idx: per cascade (T, S, 2) int32, the two pool indices a split compares.
        split_thresh: per cascade (T, S) float32, go left if ``f[idx1] - f[idx2] > thresh``.
        leaf_values: per cascade (T, S + 1, P, 2) float32 shape increments.
        anchor_idx: per cascade (F,) int32, the landmark each pool pixel is anchored to.
        deltas: per cascade (F, 2) float32, offset of each pool pixel from its anchor, in the
            normalised frame of the initial shape.
        sha256: hex digest of the source file (empty if parsed from bytes without a file).
    """

    initial_shape: np.ndarray
    split_idx: tuple
    split_thresh: tuple
    leaf_values: tuple
    anchor_idx: tuple
    deltas: tuple
    sha256: str = ""

    @property
    def num_points(self) -> int:
        return int(self.initial_shape.shape[0])

    @property
    def num_cascades(self) -> int:
        return len(self.split_idx)

    def save_npz(self, path) -> None:
        """Write the model as an uncompressed ``.npz`` (atomically: temp file + rename)."""
        arrays = {"format": np.array(CACHE_FORMAT), "sha256": np.array(self.sha256),
                  "initial_shape": self.initial_shape}
        for c in range(self.num_cascades):
            arrays[f"split_idx_{c}"] = self.split_idx[c]
            arrays[f"split_thresh_{c}"] = self.split_thresh[c]
            arrays[f"leaf_values_{c}"] = self.leaf_values[c]
            arrays[f"anchor_idx_{c}"] = self.anchor_idx[c]
            arrays[f"deltas_{c}"] = self.deltas[c]
        path = Path(path)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **arrays)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; a cache may be shared
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise

    @classmethod
    def load_npz(cls, path) -> "ShapeModel":
        """Read a model written by :meth:`save_npz`; raises ``ValueError`` if it is inconsistent."""
        with np.load(path, allow_pickle=False) as z:
            if int(z["format"]) != CACHE_FORMAT:
                raise ValueError(f"{path}: cache format {int(z['format'])}, expected {CACHE_FORMAT}")
            init = z["initial_shape"]
            C = 0
            while f"split_idx_{C}" in z.files:
                C += 1
            parts = {k: tuple(z[f"{k}_{c}"] for c in range(C))
                     for k in ("split_idx", "split_thresh", "leaf_values", "anchor_idx", "deltas")}
            model = cls(initial_shape=init, sha256=str(z["sha256"]), **parts)
        model.validate()
        return model

    def validate(self) -> None:
        """Check shapes, dtypes and index ranges (used for cached files); raises ``ValueError``."""
        init = self.initial_shape
        if init.ndim != 2 or init.shape[1] != 2 or init.shape[0] < 1 or init.dtype != np.float32:
            raise ValueError("initial_shape must be (P, 2) float32")
        P = init.shape[0]
        C = self.num_cascades
        if C == 0 or not all(len(x) == C for x in (self.split_thresh, self.leaf_values,
                                                     self.anchor_idx, self.deltas)):
            raise ValueError("inconsistent number of cascades")
        for c in range(C):
            si, st, lv = self.split_idx[c], self.split_thresh[c], self.leaf_values[c]
            ai, de = self.anchor_idx[c], self.deltas[c]
            if si.ndim != 3 or si.shape[2] != 2 or st.shape != si.shape[:2]:
                raise ValueError(f"cascade {c}: bad split arrays")
            T, S = st.shape
            if lv.shape != (T, S + 1, P, 2) or lv.dtype != np.float32 or st.dtype != np.float32:
                raise ValueError(f"cascade {c}: bad leaf array")
            F = ai.shape[0]
            if ai.ndim != 1 or de.shape != (F, 2) or de.dtype != np.float32:
                raise ValueError(f"cascade {c}: bad feature pool arrays")
            if F and (ai.min() < 0 or ai.max() >= P):
                raise ValueError(f"cascade {c}: anchor index out of range")
            if si.size and (si.min() < 0 or si.max() >= max(F, 1) or F == 0):
                raise ValueError(f"cascade {c}: split index out of range")


# --------------------------------------------------------------------------------------------
# Token chain


def token_starts(buf, block: int = 8192, group: int = 2048, _force_sequential=False) -> np.ndarray:
    """Byte offsets of every token of a dlib stream ``buf`` (bytes or uint8 array).

    Returns an int64 array of increasing offsets (all inside the buffer); the first is 0. A token's
    length is ``1 + (control & 0x0F)``; in a truncated stream the last token's payload runs past the
    end (the caller checks). The chain is followed by vectorised walkers started every ``block``
    bytes, ``group`` walkers at a time (see the module docstring); the result equals a
    byte-by-byte walk.
    """
    b = np.frombuffer(buf, dtype=np.uint8) if not isinstance(buf, np.ndarray) else buf
    N = int(b.size)
    if N == 0:
        return np.zeros(1, dtype=np.int64)[:0]
    L = np.zeros(N + 40, dtype=np.uint8)  # past the end: length 0, so walkers stop there
    np.bitwise_and(b, 0x0F, out=L[:N])
    L[:N] += 1
    if _force_sequential or N < 4 * block:
        return np.asarray(_seq_chain(L, 0, N)[:-1], dtype=np.int64)

    pdt = np.int32 if N < 2**31 - 64 else np.int64
    margin = 512
    out = []
    true_pos = 0
    region = block * group
    gstart = 0
    while gstart < N and true_pos < N:
        gend = min(gstart + region, N)
        if true_pos >= gend:  # a long token jumped over this whole group (cannot happen: <= 9 bytes)
            gstart = gend
            continue
        starts = [true_pos] + list(range(gstart + block, gend, block))
        starts = [s for s in starts if s >= true_pos]
        starts = sorted(set(starts))
        W = len(starts)
        st = np.asarray(starts, dtype=pdt)
        targets = np.empty(W, dtype=np.int64)
        targets[:-1] = st[1:].astype(np.int64) + margin
        targets[-1] = gend + margin
        np.minimum(targets, N, out=targets)
        # step all walkers until each has passed its target
        T0 = int((block + margin) / 1.8) + 16
        rows = [st]
        g = np.empty(W, dtype=np.uint8)
        cur = st
        while True:
            chunk = np.empty((T0, W), dtype=pdt)
            for s in range(T0):
                np.take(L, cur, out=g)
                np.add(cur, g, out=chunk[s], casting="unsafe")
                cur = chunk[s]
            rows.append(chunk)
            if bool((cur.astype(np.int64) >= targets).all()):
                break
        P = np.concatenate([r.reshape(-1, W) for r in rows], axis=0)  # (steps, W)
        seg = _merge_walkers(P, st, true_pos, gend)
        if seg is None:  # some walker never fell into step: walk this group byte by byte
            chain = _seq_chain(L, true_pos, gend)
            out.append(np.asarray(chain[:-1], dtype=np.int64))
            true_pos = chain[-1]
        else:
            inside, true_pos = seg
            out.append(inside)
        gstart = gend
    return np.concatenate(out).astype(np.int64) if out else np.zeros(0, dtype=np.int64)


def _merge_walkers(P: np.ndarray, st: np.ndarray, true_pos: int, gend: int, q: int = 96):
    """Combine walker paths ``P`` (steps x W, column k started at ``st[k]``, column 0 on the true
    chain) into the true token starts in ``[true_pos, gend)`` and the first start ``>= gend``.

    Walker ``k`` joins the true chain at the first position of walker ``k-1`` (already true from its
    own join point) at or after ``st[k]`` that walker ``k`` also visits; the search looks at the
    first ``q`` steps of both. Returns None if some walker did not join within that window.
    """
    T, W = P.shape
    start = np.zeros(W, dtype=np.int64)  # first true step of each walker
    end = np.empty(W, dtype=np.int64)  # one past its last true step
    if W > 1:
        cols = np.arange(W - 1)
        # step where walker k-1 first reaches st[k]: vectorised binary search down each column
        lo = np.zeros(W - 1, dtype=np.int64)
        hi = np.full(W - 1, T, dtype=np.int64)
        target = st[1:].astype(np.int64)
        while True:
            act = lo < hi
            if not act.any():
                break
            mid = (lo + hi) // 2
            ge = P[np.minimum(mid, T - 1), cols] >= target
            hi = np.where(act & ge, mid, hi)
            lo = np.where(act & ~ge, mid + 1, lo)
        first = lo
        steps = np.minimum(first[:, None] + np.arange(q)[None, :], T - 1)
        A = P[steps, cols[:, None]].astype(np.int64)  # (W-1, q) walker k-1 from st[k] on
        Bq = P[:q, 1:].T.astype(np.int64)  # (W-1, q) walker k's first q positions (sorted rows)
        off = (cols.astype(np.int64) << 40)[:, None]
        bflat = (Bq + off).ravel()
        aflat = (A + off).ravel()
        pos = np.minimum(np.searchsorted(bflat, aflat), bflat.size - 1)
        eq = (bflat[pos] == aflat).reshape(W - 1, q)
        if not eq.any(axis=1).all():
            return None
        j = np.argmax(eq, axis=1)
        end[:-1] = first + j  # the join point ends walker k-1's segment ...
        start[1:] = pos.reshape(W - 1, q)[cols, j] - cols * q  # ... and starts walker k's
        if (end[:-1] > T).any() or (start[1:] >= q).any():  # pragma: no cover - defensive
            return None
    last = np.ascontiguousarray(P[:, W - 1])
    end[W - 1] = np.searchsorted(last, gend, side="left")
    if end[W - 1] >= T:  # pragma: no cover - the last walker always passes gend
        return None
    if (end <= start).any():  # pragma: no cover - defensive
        return None
    # segments follow each other: walker k's last true start < walker k+1's first
    if W > 1 and (P[end[:-1] - 1, np.arange(W - 1)] >= P[start[1:], np.arange(1, W)]).any():
        return None  # pragma: no cover - would mean a bug; the caller then walks sequentially
    inside = np.concatenate([P[start[k]:end[k], k] for k in range(W)])
    return inside, int(last[end[W - 1]])


def _seq_chain(L: np.ndarray, start: int, stop: int) -> list:
    """Token starts in ``[start, stop)`` followed by the first start ``>= stop`` (pure Python).

    ``L`` holds each byte's token length (``1 + low nibble``); ``stop`` must not exceed the data.
    """
    lb = memoryview(L)
    out = []
    p = start
    while p < stop:
        out.append(p)
        p += lb[p]
    out.append(p)
    return out


# --------------------------------------------------------------------------------------------
# Structure reader


def _ctrl_table(kind: str) -> np.ndarray:
    maxn = {"u": 8, "l": 8, "i": 4, "m": 8, "e": 2}[kind]
    c = np.arange(256)
    n = c & 0x0F
    ok = ((c & 0x70) == 0) & (n >= 1) & (n <= maxn)
    if kind == "u":
        ok &= (c & 0x80) == 0
    return ok


class _ValView:
    """``tokens.val[idx]``: signed token values."""

    def __init__(self, tk):
        self.tk = tk

    def __getitem__(self, idx):
        if isinstance(idx, (int, np.integer)):
            v = int(self.tk.mag[idx])
            return -v if self.tk.ctrl[idx] & 0x80 else v
        return self.tk.values(idx)


class _Tokens:
    """Decoded token stream: control bytes, magnitudes, signed values, byte offsets."""

    def __init__(self, buf: bytes, path):
        self.path = path
        b = np.frombuffer(buf, dtype=np.uint8)
        self.nbytes = N = b.size
        starts = token_starts(b)
        pad = np.zeros(N + 16, dtype=np.uint8)
        pad[:N] = b
        ctrl = pad[starts]
        # only the last token can run past the end of the file
        n_complete = starts.size
        if n_complete and int(starts[-1]) + 1 + (int(ctrl[-1]) & 0x0F) > N:
            n_complete -= 1
        self.n_complete = n_complete
        self.end = (int(starts[n_complete - 1]) + 1 + (int(ctrl[n_complete - 1]) & 0x0F)
                    if n_complete else 0)
        # the 8 bytes after each control byte, little endian, masked to the payload length;
        # in chunks, so the temporaries stay small
        u64 = np.ndarray(shape=(N + 7,), dtype="<u8", buffer=pad, offset=1, strides=(1,))
        masks = np.array([(1 << (8 * n)) - 1 if n < 8 else (1 << 64) - 1 for n in range(16)],
                         dtype=np.uint64)
        raw = np.empty(starts.size, dtype=np.uint64)
        step = 1 << 20
        for i in range(0, starts.size, step):
            sl = slice(i, i + step)
            raw[sl] = u64[starts[sl]]  # fancy indexing (np.take is slow on unaligned views)
            raw[sl] &= masks.take(ctrl[sl] & np.uint8(0x0F))
        self.mag = raw.view(np.int64)  # magnitudes >= 2**62 are flagged as invalid in check()
        self.ctrl = ctrl
        self.starts = starts
        self.pos = 0  # the cursor (token index)

    def values(self, idx):
        """Signed values of tokens ``idx`` (magnitude with the control byte's sign)."""
        v = self.mag[idx]
        return np.where(self.ctrl[idx] & 0x80, -v, v)

    @property
    def val(self):
        return _ValView(self)

    # -- errors --------------------------------------------------------------------------
    def offset(self, t: int) -> int:
        return int(self.starts[t]) if t < self.starts.size else self.nbytes

    def fail(self, t: int, what: str):
        raise ModelFormatError(self.path, self.offset(t), what)

    def need(self, t_end: int, what: str):
        """Raise a truncation error unless tokens ``[..., t_end)`` are complete."""
        if t_end > self.n_complete:
            raise ModelFormatError(self.path, self.nbytes,
                                   f"file ends inside {what} (truncated file?)")

    # -- validation ----------------------------------------------------------------------
    def check(self, idx: np.ndarray, kind: str, what: str) -> None:
        """Validate tokens ``idx`` as integers of ``kind`` ('u' unsigned long, 'l' long,
        'i' int, 'm' int64 mantissa, 'e' int16 exponent)."""
        if idx.size == 0:
            return
        self.need(int(idx.max()) + 1, what)
        c = self.ctrl[idx]
        # one lookup table over the control byte: reserved bits, zero or too many bytes, sign
        ok_ctrl = _ctrl_table(kind)
        bad = ~ok_ctrl[c]
        lim = 32767 if kind == "e" else (1 << 62) - 1
        mag = self.mag[idx]
        bad |= (mag > lim) | (mag < 0)  # < 0: a full 8-byte magnitude >= 2**63
        if bad.any():
            k = int(np.argmax(bad))
            t = int(idx.flat[k])
            cc = int(self.ctrl[t])
            if cc & 0x70:
                why = f"control byte 0x{cc:02x} has reserved bits set (text-format or not a dlib file)"
            elif cc & 0x0F == 0:
                why = f"control byte 0x{cc:02x} gives a zero-length integer"
            elif kind == "u" and cc & 0x80:
                why = "negative value where an unsigned integer is required"
            else:
                why = f"integer does not fit its type (control byte 0x{cc:02x})"
            self.fail(t, f"{what}: {why}")

    def scalar(self, kind: str, what: str) -> int:
        t = self.pos
        self.check(np.array([t]), kind, what)
        self.pos += 1
        return int(self.val[t])

    def size(self, what: str, per_item: int) -> int:
        """Read a vector size; reject sizes that cannot fit in the rest of the file."""
        t = self.pos
        n = self.scalar("u", what)
        if n * per_item > self.starts.size - self.pos:
            self.fail(t, f"{what}: size {n} is larger than the rest of the file can hold "
                      "(truncated file?)")
        return n

    def floats(self, idx_mant: np.ndarray, what: str) -> np.ndarray:
        """Decode floats whose mantissa tokens are ``idx_mant`` (exponents follow each one)."""
        idx_exp = idx_mant + 1
        self.check(idx_mant, "m", what)
        self.check(idx_exp, "e", what)
        m = self.val[idx_mant]
        e = self.val[idx_exp]
        if (np.abs(m) >= 1 << 24).any() or (e >= _EXP_INF).any():
            bad = (np.abs(m) >= 1 << 24) | (e >= _EXP_INF)
            t = int(idx_mant.flat[int(np.argmax(bad))])
            if e.flat[int(np.argmax(bad))] >= _EXP_INF:
                self.fail(t, f"{what}: non-finite float (inf/NaN)")
            self.fail(t, f"{what}: float mantissa wider than 24 bits")
        with np.errstate(over="ignore"):
            v = np.ldexp(m.astype(np.float32), e.astype(np.int32))
        if v.dtype != np.float32:
            v = v.astype(np.float32)
        if not np.isfinite(v).all():
            t = int(idx_mant.flat[int(np.argmax(~np.isfinite(v)))])
            self.fail(t, f"{what}: float overflows")
        return v


def parse_model_bytes(buf: bytes, path="<bytes>", sha256: str = "") -> ShapeModel:
    """Parse a dlib ``shape_predictor`` from its serialised bytes (see the module docstring)."""
    if len(buf) == 0:
        raise ModelFormatError(path, 0, "empty file")
    tk = _Tokens(buf, path)
    version = tk.scalar("i", "version")
    if version != 1:
        tk.fail(0, f"unsupported shape_predictor version {version} (expected 1)")

    # initial_shape: matrix<float,0,1>
    t_hdr = tk.pos
    nr = tk.scalar("l", "initial_shape rows")
    nc = tk.scalar("l", "initial_shape columns")
    if nr < 0 or nc < 0:
        nr, nc = -nr, -nc
    if nc != 1 or nr < 2 or nr % 2:
        tk.fail(t_hdr, f"initial_shape must be a column of 2*P values, got {nr}x{nc}")
    twoP = nr
    P = twoP // 2
    if 2 * twoP > tk.starts.size - tk.pos:
        tk.fail(t_hdr, f"initial_shape size {nr} is larger than the rest of the file "
                    "(truncated file?)")
    init = tk.floats(tk.pos + 2 * np.arange(twoP), "initial_shape")
    tk.pos += 2 * twoP

    # forests
    C = tk.size("number of cascades", 1)
    if C == 0:
        tk.fail(tk.pos - 1, "model has no cascades")
    split_idx, split_thr, leaves = [], [], []
    for c in range(C):
        what = f"cascade {c}"
        T = tk.size(f"{what}: number of trees", 3)
        t0 = tk.pos
        tk.need(t0 + 1, f"{what} tree 0")
        S = tk.scalar("u", f"{what} tree 0: number of splits")
        tk.pos = t0
        leaf_len = 2 + 2 * twoP
        tree_len = 1 + 4 * S + 1 + (S + 1) * leaf_len
        if T * tree_len > tk.starts.size - t0:
            # either truncated, or trees of different sizes; say which
            tk.need(t0 + T * tree_len, f"{what} ({T} trees of {S} splits)")
        starts = t0 + tree_len * np.arange(T, dtype=np.int64)
        # structural tokens of every tree
        tk.check(starts, "u", f"{what}: split count")
        bad = tk.val[starts] != S
        if bad.any():
            k = int(np.argmax(bad))
            tk.fail(int(starts[k]), f"{what} tree {k}: {int(tk.val[starts[k]])} splits, but tree 0 "
                    f"has {S} (trees of different depth are not supported)")
        nl = starts + 1 + 4 * S
        tk.check(nl, "u", f"{what}: leaf count")
        bad = tk.val[nl] != S + 1
        if bad.any():
            k = int(np.argmax(bad))
            tk.fail(int(nl[k]), f"{what} tree {k}: {int(tk.val[nl[k]])} leaves for {S} splits "
                    f"(expected {S + 1})")
        sp = starts[:, None] + 1 + 4 * np.arange(S)[None, :]  # (T, S) token of idx1
        tk.check(sp, "u", f"{what}: split feature index")
        tk.check(sp + 1, "u", f"{what}: split feature index")
        idx = np.stack([tk.val[sp], tk.val[sp + 1]], axis=-1)
        thr = tk.floats(sp + 2, f"{what}: split threshold").reshape(T, S)
        lh = nl[:, None] + 1 + leaf_len * np.arange(S + 1)[None, :]  # (T, S+1) leaf headers
        tk.check(lh, "l", f"{what}: leaf matrix rows")
        tk.check(lh + 1, "l", f"{what}: leaf matrix columns")
        r, cc = tk.val[lh], tk.val[lh + 1]
        flip = (r < 0) | (cc < 0)
        r = np.where(flip, -r, r)
        cc = np.where(flip, -cc, cc)
        bad = (r != twoP) | (cc != 1)
        if bad.any():
            k = int(np.argmax(bad.ravel()))
            t = int(lh.ravel()[k])
            tk.fail(t, f"{what}: leaf vector is {int(r.ravel()[k])}x{int(cc.ravel()[k])}, expected "
                    f"{twoP}x1")
        lm = lh[:, :, None] + 2 + 2 * np.arange(twoP)[None, None, :]
        lv = tk.floats(lm, f"{what}: leaf value").reshape(T, S + 1, P, 2)
        split_idx.append(idx.astype(np.int32) if idx.size and idx.max() < 2**31 else idx)
        split_thr.append(np.ascontiguousarray(thr, dtype=np.float32))
        leaves.append(np.ascontiguousarray(lv, dtype=np.float32))
        tk.pos = t0 + T * tree_len

    # anchor_idx: vector<vector<unsigned long>>
    t_c = tk.pos
    Ca = tk.size("anchor_idx: number of cascades", 1)
    if Ca != C:
        tk.fail(t_c, f"anchor_idx has {Ca} cascades, the forests {C}")
    anchors = []
    for c in range(C):
        F = tk.size(f"cascade {c}: feature pool size", 1)
        ia = tk.pos + np.arange(F)
        tk.check(ia, "u", f"cascade {c}: anchor index")
        a = tk.val[ia]
        if F and (a >= P).any():
            k = int(np.argmax(a >= P))
            tk.fail(int(ia[k]), f"cascade {c}: anchor index {int(a[k])} >= number of points {P}")
        anchors.append(a.astype(np.int32))
        tk.pos += F

    # deltas: vector<vector<vector<float,2>>>
    t_c = tk.pos
    Cd = tk.size("deltas: number of cascades", 1)
    if Cd != C:
        tk.fail(t_c, f"deltas has {Cd} cascades, the forests {C}")
    deltas = []
    for c in range(C):
        t_f = tk.pos
        F = tk.size(f"cascade {c}: number of pixel deltas", 4)
        if F != anchors[c].size:
            tk.fail(t_f, f"cascade {c}: {F} deltas but {anchors[c].size} anchors")
        d = tk.floats(tk.pos + 2 * np.arange(2 * F), f"cascade {c}: pixel delta").reshape(F, 2)
        deltas.append(np.ascontiguousarray(d, dtype=np.float32))
        tk.pos += 4 * F
        bad = split_idx[c] >= F
        if bad.any():
            tk.fail(t_f, f"cascade {c}: a split uses pool index {int(split_idx[c].max())} but the "
                    f"pool has {F} pixels")

    if tk.pos != tk.starts.size or tk.end != len(buf):
        off = tk.offset(tk.pos)
        raise ModelFormatError(path, off, f"{len(buf) - off} unexpected trailing bytes after the model")

    model = ShapeModel(
        initial_shape=np.ascontiguousarray(init.reshape(P, 2), dtype=np.float32),
        split_idx=tuple(np.ascontiguousarray(x) for x in split_idx),
        split_thresh=tuple(split_thr),
        leaf_values=tuple(leaves),
        anchor_idx=tuple(anchors),
        deltas=tuple(deltas),
        sha256=sha256,
    )
    _freeze(model)
    return model


def _freeze(model: ShapeModel) -> None:
    arrs = [model.initial_shape]
    for k in ("split_idx", "split_thresh", "leaf_values", "anchor_idx", "deltas"):
        arrs.extend(getattr(model, k))
    for a in arrs:
        a.setflags(write=False)


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            chunk = fh.read(1 << 22)
            if not chunk:
                break
            h.update(chunk)
    return h.hexdigest()


def parse_model(path) -> ShapeModel:
    """Parse a dlib ``shape_predictor`` ``.dat`` file (no cache)."""
    path = Path(path)
    try:
        buf = path.read_bytes()
    except OSError as exc:
        raise ModelFormatError(path, 0, f"cannot read the file: {exc.strerror or exc}") from exc
    return parse_model_bytes(buf, path, hashlib.sha256(buf).hexdigest())


def load_model(path, cache: bool = True) -> ShapeModel:
    """Load a model, parsing it once and caching it as ``.npz`` keyed by the file's SHA-256.

    The cache lives in ``facecore.paths.cache_dir("landmarks")``; an unreadable or inconsistent
    cache entry is ignored and rewritten. ``cache=False`` parses and writes nothing.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"shape predictor model not found: {path}")
    if not cache:
        return parse_model(path)
    from facecore.paths import cache_dir

    digest = file_sha256(path)
    cfile = cache_dir("landmarks") / f"shape_predictor_{digest}.v{CACHE_FORMAT}.npz"
    if cfile.is_file():
        try:
            model = ShapeModel.load_npz(cfile)
            if model.sha256 == digest:
                _freeze(model)
                return model
        except (OSError, ValueError, KeyError):
            pass  # rebuild below
    buf = path.read_bytes()
    model = parse_model_bytes(buf, path, digest)
    try:
        model.save_npz(cfile)
    except OSError:
        pass  # a read-only cache only costs time
    return model


# --------------------------------------------------------------------------------------------
# Writer (dlib's serialisation; for exporting models and for tests with synthetic models)


def _enc_int(v: int, out: bytearray) -> None:
    v = int(v)
    neg = v < 0
    a = -v if neg else v
    n = max(1, (a.bit_length() + 7) // 8)
    if n > 8:
        raise ValueError(f"integer {v} does not fit dlib's 8-byte format")
    out.append(n | (0x80 if neg else 0))
    out += a.to_bytes(n, "little")


def _enc_float(v, out: bytearray) -> None:
    import math

    v = float(np.float32(v))
    if math.isnan(v) or math.isinf(v):
        raise ValueError("cannot serialise non-finite floats")
    m, e = math.frexp(v)
    mant = int(m * (1 << 24))
    exp = e - 24
    for _ in range(8):
        if mant & 0xFF:
            break
        mant >>= 8
        exp += 8
    _enc_int(mant, out)
    _enc_int(exp, out)


def serialize_model(model: ShapeModel) -> bytes:
    """dlib's byte serialisation of ``model`` (what ``dlib.serialize(shape_predictor)`` writes).

    Pure Python: fine for small models; the 100 MB 68-point model takes tens of seconds."""
    out = bytearray()
    _enc_int(1, out)
    init = np.asarray(model.initial_shape, dtype=np.float32).reshape(-1)
    _enc_int(-init.size, out)
    _enc_int(-1, out)
    for v in init.tolist():
        _enc_float(v, out)
    C = model.num_cascades
    _enc_int(C, out)
    for c in range(C):
        si, st, lv = model.split_idx[c], model.split_thresh[c], model.leaf_values[c]
        T, S = st.shape
        _enc_int(T, out)
        for t in range(T):
            _enc_int(S, out)
            for j in range(S):
                _enc_int(int(si[t, j, 0]), out)
                _enc_int(int(si[t, j, 1]), out)
                _enc_float(st[t, j], out)
            _enc_int(S + 1, out)
            for leaf in range(S + 1):
                vals = lv[t, leaf].reshape(-1)
                _enc_int(-vals.size, out)
                _enc_int(-1, out)
                for v in vals.tolist():
                    _enc_float(v, out)
    _enc_int(C, out)
    for c in range(C):
        a = model.anchor_idx[c]
        _enc_int(a.size, out)
        for v in a.tolist():
            _enc_int(v, out)
    _enc_int(C, out)
    for c in range(C):
        d = model.deltas[c]
        _enc_int(d.shape[0], out)
        for x, y in d.tolist():
            _enc_float(x, out)
            _enc_float(y, out)
    return bytes(out)
