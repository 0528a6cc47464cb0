"""TRACK.npz: save/load round trip, clear errors, and cache validity (is_current)."""

from __future__ import annotations

import numpy as np
import pytest

import facecore
from facecore import model
from facecore.track.trackfile import Track, TrackFileError


def _track(n=4, **kw):
    base = dict(
        video="clip.mp4", fps=25.0, width=320, height=240, focal_px=300.0,
        frame=np.arange(n), time=np.arange(n) / 25.0, status=np.array([0, 1, 2, 3][:n], np.int8),
        confidence=np.linspace(0.2, 0.9, n).astype(np.float32), quaternion=np.tile([1.0, 0, 0, 0], (n, 1)),
        rotation_deg=np.zeros((n, 3)), translation=np.tile([0.0, 0, 600], (n, 1)),
        expression=np.random.default_rng(0).normal(size=(n, 3)).astype(np.float32),
        identity=np.zeros(5, np.float32), landmarks=np.zeros((n, 68, 2), np.float32),
        expression_names=["a", "b", "c"], model_version=model.load("tracking").version,
        meta={"facecore_version": facecore.__version__},
    )
    base.update(kw)
    return Track(**base)


def test_round_trip(tmp_path):
    t = _track()
    t.quaternion[2] = np.nan  # a lost frame
    u = Track.load(t.save(tmp_path / "t.npz"))
    assert np.array_equal(u.expression, t.expression) and u.expression_names == t.expression_names
    assert np.isnan(u.quaternion[2]).all() and u.status_names == ["ok", "low_confidence", "lost", "reinit"]
    # frame 0 is ok but below 0.35, frame 1 flagged low_confidence, frame 2 lost: only the reinit frame 3 is usable
    assert u.usable(0.35).tolist() == [False, False, False, True]


def test_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(TrackFileError, match="bad.npz"):
        Track.load(bad)
    with pytest.raises(TrackFileError, match="missing.npz"):
        Track.load(tmp_path / "missing.npz")
    with pytest.raises(TrackFileError, match="landmarks"):
        _track(landmarks=np.zeros((3, 68, 2))).save(tmp_path / "x.npz")


def test_cached_track_is_current_only_for_this_version_and_model():
    assert _track().is_current()
    assert not _track(meta={"facecore_version": "0.0.0"}).is_current()
    assert not _track(meta={}).is_current()
    assert not _track(model_version="another-model").is_current()
