"""dlib shape_predictor reader: token chain, parsing, validation, cache, synthetic user models."""

from __future__ import annotations

import time

import numpy as np
import pytest

from facecore.landmarks import ModelFormatError, ShapePredictor
from facecore.landmarks import dlib_format as df

dlib = pytest.importorskip("dlib")


def _sequential_starts(buf: bytes) -> list:
    out, p = [], 0
    while p < len(buf):
        out.append(p)
        p += 1 + (buf[p] & 0x0F)
    return out


def random_model(seed=0, P=7, C=3, T=20, depth=3, F=40) -> df.ShapeModel:
    """A random but well-formed model (any number of points, any depth)."""
    rng = np.random.default_rng(seed)
    S = 2**depth - 1
    return df.ShapeModel(
        initial_shape=rng.uniform(0.1, 0.9, (P, 2)).astype(np.float32),
        split_idx=tuple(rng.integers(0, F, (T, S, 2)).astype(np.int32) for _ in range(C)),
        split_thresh=tuple(rng.uniform(-40, 40, (T, S)).astype(np.float32) for _ in range(C)),
        leaf_values=tuple(rng.normal(0, 0.01, (T, S + 1, P, 2)).astype(np.float32)
                          for _ in range(C)),
        anchor_idx=tuple(rng.integers(0, P, F).astype(np.int32) for _ in range(C)),
        deltas=tuple(rng.normal(0, 0.15, (F, 2)).astype(np.float32) for _ in range(C)),
    )


@pytest.fixture(scope="module")
def predictor68():
    return ShapePredictor.load()


@pytest.fixture(scope="session")
def model68_path():
    from facecore.landmarks import default_model_path

    return default_model_path()


def test_model68_contents(predictor68):
    m = predictor68.model
    assert m.num_points == 68 and m.num_cascades == 15
    assert all(t.shape == (500, 15) for t in m.split_thresh)
    assert all(lv.shape == (500, 16, 68, 2) for lv in m.leaf_values)
    assert all(a.shape == (500,) for a in m.anchor_idx)
    # first float of the file: bytes 03 4d 38 f1 | 81 1d -> 15808589 * 2**-29
    assert m.initial_shape[0, 0] == np.float32(15808589 * 2.0**-29)
    assert 0.029 < m.initial_shape[:, 0].min() < m.initial_shape[:, 0].max() < 0.972
    assert max(np.abs(t).max() for t in m.split_thresh) <= 64
    assert max(np.abs(lv).max() for lv in m.leaf_values) < 0.062


def test_token_chain_matches_byte_walk(model68_path):
    buf = model68_path.read_bytes()[: 3_000_000]
    ref = np.asarray(_sequential_starts(buf))
    got = df.token_starts(buf, block=4096, group=64)  # many walker groups
    assert np.array_equal(got, ref)
    assert np.array_equal(df.token_starts(buf, _force_sequential=True), ref)


def test_token_chain_random_streams():
    rng = np.random.default_rng(3)
    for trial in range(4):
        # random tokens with 1..8 payload bytes of random content, some with the sign bit
        n = rng.integers(1, 9, 60_000)
        parts = []
        for k in n:
            parts.append(bytes([int(k) | (0x80 if rng.random() < 0.3 else 0)]))
            parts.append(rng.integers(0, 256, int(k)).astype(np.uint8).tobytes())
        buf = b"".join(parts)
        if trial == 3:
            buf = buf[:-3]  # truncated inside the last token
        ref = np.asarray(_sequential_starts(buf))
        assert np.array_equal(df.token_starts(buf, block=2048, group=16), ref)


def test_serialize_parse_roundtrip_and_dlib_agrees(tmp_path, samples):
    import cv2

    for depth, P in ((3, 7), (5, 11), (1, 3)):  # depth 5: general traversal (no lookup table)
        m = random_model(seed=depth, P=P, depth=depth)
        path = tmp_path / f"m{depth}.dat"
        path.write_bytes(df.serialize_model(m))
        m2 = df.parse_model(path)
        assert np.array_equal(m2.initial_shape, m.initial_shape)
        for a, b in zip(m.leaf_values + m.split_thresh + m.deltas,
                        m2.leaf_values + m2.split_thresh + m2.deltas):
            assert np.array_equal(a, b)
        # dlib itself loads our serialisation and predicts exactly what we predict
        d = dlib.shape_predictor(str(path))
        sp = ShapePredictor(m2)
        img = cv2.imread(str(samples("lenna")))[:, :, ::-1].copy()
        for box in [(218, 219, 373, 374), (0, 0, 100, 100), (400, 400, 520, 520),
                    (-50, -30, 60, 80)]:
            ref = np.array([[p.x, p.y] for p in d(img, dlib.rectangle(*box)).parts()])
            assert ref.shape == (P, 2)
            assert np.array_equal(sp.predict(img, box), ref), (depth, box)


def _err(buf, path="m.dat"):
    with pytest.raises(ModelFormatError) as ei:
        df.parse_model_bytes(buf, path)
    return ei.value


def test_truncated_and_corrupt_synthetic_models():
    buf = df.serialize_model(random_model())
    assert df.parse_model_bytes(buf).num_points == 7
    # every truncation point gives a clear error, never a model
    for cut in list(range(0, 200, 7)) + list(range(len(buf) - 40, len(buf))):
        e = _err(buf[:cut])
        assert "m.dat" in str(e) and e.offset <= len(buf)
    assert "empty" in str(_err(b""))
    e = _err(buf[:1000])
    assert "truncated" in str(e) and e.offset == 1000
    # wrong version
    assert "version" in str(_err(b"\x01\x02" + buf[2:]))
    # reserved bits set in the first control byte (old text format / not a dlib file)
    assert "reserved bits" in str(_err(b"\x31" + buf[1:]))
    assert "reserved bits" in str(_err(b"hello world, not a model" * 10))
    # trailing garbage
    e = _err(buf + b"\x01\x05")
    assert "trailing" in str(e) and e.offset == len(buf)
    # a negative vector size (number of cascades) where an unsigned is required
    tk_starts = df.token_starts(buf)
    t_cascades = 1 + 2 + 2 * 14  # version, 2 header tokens, 14 floats (2 tokens each)
    off = int(tk_starts[t_cascades])
    bad = bytearray(buf)
    bad[off] |= 0x80
    e = _err(bytes(bad))
    assert "unsigned" in str(e) and e.offset == off
    # a zero-length integer in the middle of a leaf
    bad = bytearray(buf)
    mid = int(tk_starts[len(tk_starts) // 2])
    bad[mid] = 0x00
    _err(bytes(bad))


def test_split_index_out_of_range_is_rejected():
    m = random_model()
    idx = [x.copy() for x in m.split_idx]
    idx[1][3, 2, 0] = 40  # pool has 40 pixels: 0..39
    bad = df.ShapeModel(m.initial_shape, tuple(idx), m.split_thresh, m.leaf_values,
                        m.anchor_idx, m.deltas)
    e = _err(df.serialize_model(bad))
    assert "pool" in str(e)


@pytest.mark.slow
def test_truncated_real_model_fails_fast(model68_path, tmp_path):
    buf = model68_path.read_bytes()
    p = tmp_path / "truncated.dat"
    p.write_bytes(buf[: len(buf) // 2])
    t = time.perf_counter()
    with pytest.raises(ModelFormatError) as ei:
        ShapePredictor.load(p, cache=False)
    assert time.perf_counter() - t < 60
    assert ei.value.offset == len(buf) // 2 and "truncated" in str(ei.value)
    assert str(p) in str(ei.value)


def test_missing_model_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        ShapePredictor.load(tmp_path / "nope.dat")


def test_cache_roundtrip_and_rebuild(tmp_path, monkeypatch):
    monkeypatch.setenv("FACECORE_CACHE", str(tmp_path / "cache"))
    m = random_model(seed=5)
    path = tmp_path / "user.dat"
    path.write_bytes(df.serialize_model(m))
    a = df.load_model(path)
    files = list((tmp_path / "cache" / "landmarks").glob("*.npz"))
    assert len(files) == 1 and a.sha256 in files[0].name
    b = df.load_model(path)  # from the cache
    assert all(np.array_equal(x, y) for x, y in zip(a.leaf_values, b.leaf_values))
    files[0].write_bytes(b"garbage")  # a broken cache entry is rebuilt, not trusted
    c = df.load_model(path)
    assert np.array_equal(c.initial_shape, m.initial_shape)
    assert df.ShapeModel.load_npz(files[0]).sha256 == a.sha256
    # a different file with the same name is a different cache entry
    path.write_bytes(df.serialize_model(random_model(seed=6)))
    d = df.load_model(path)
    assert not np.array_equal(d.initial_shape, m.initial_shape)


def test_oversized_integer_is_rejected():
    buf = df.serialize_model(random_model())
    starts = df.token_starts(buf)
    t_cascades = 1 + 2 + 2 * 14
    off = int(starts[t_cascades])
    # replace the cascade count (01 03) by an 8-byte value with the top bit set
    bad = buf[:off] + b"\x08" + b"\xff" * 8 + buf[off + 2:]
    e = _err(bad)
    assert "does not fit" in str(e) and e.offset == off
