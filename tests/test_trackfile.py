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


def test_gaze_round_trip_and_older_tracks_without_gaze(tmp_path):
    """The gaze arrays (facecore.track.gaze) round-trip; a track written without them (older files) loads with
    None, and a gaze out of range or without its confidence is refused naming the file."""
    g = np.full((4, 2, 2), np.nan, np.float32)
    g[1] = [[0.1, -0.05], [0.12, -0.04]]
    c = np.zeros((4, 2), np.float32)
    c[1] = [0.8, 0.7]
    u = Track.load(_track(gaze=g, gaze_confidence=c).save(tmp_path / "g.npz"))
    assert np.array_equal(u.gaze, g, equal_nan=True) and np.array_equal(u.gaze_confidence, c)
    assert u.to_json_dict()["frames"][1]["gaze"] == [[0.1, -0.05], [0.12, -0.04]]
    old = Track.load(_track().save(tmp_path / "old.npz"))
    assert old.gaze is None and old.gaze_confidence is None and "gaze" not in old.to_json_dict()["frames"][0]
    with pytest.raises(TrackFileError, match=r"bad.npz: 'gaze' at frame 1 is out of range"):
        _track(gaze=g * 100, gaze_confidence=c).save(tmp_path / "bad.npz")
    with pytest.raises(TrackFileError, match=r"bad.npz: 'gaze' and 'gaze_confidence' must be given together"):
        _track(gaze=g).save(tmp_path / "bad.npz")
