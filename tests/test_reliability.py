"""Issue 11: never lose or corrupt a user's file, never give a silently wrong result. Each test carries the
repro of its item (numbers as in the issue); the batch items (2, 7, 8) are tested with ``facecore batch``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import facecore
from facecore import model, paths
from facecore import video as fvideo
from facecore.cli import main as cli
from facecore.fap import fapfile
from facecore.retarget import mapping as M
from facecore.track.trackfile import Track, TrackFileError


def _carphone(samples, n):
    with fvideo.open(samples("carphone")) as v:
        return [f.image for f, _ in zip(v, range(n))], v.fps


def _write_video(path, frames, fps=25.0):
    with fvideo.writer(path, fps=fps, size=(frames[0].shape[1], frames[0].shape[0]), fourcc="MJPG") as w:
        for f in frames:
            w.write(f)
    return path


def _synthetic_track(n=4, **kw):
    base = dict(video="clip.mp4", fps=25.0, width=320, height=240, focal_px=300.0, frame=np.arange(n),
                time=np.arange(n) / 25.0, status=np.zeros(n, np.int8), confidence=np.full(n, 0.9, np.float32),
                quaternion=np.tile([1.0, 0, 0, 0], (n, 1)), rotation_deg=np.zeros((n, 3)),
                translation=np.tile([0.0, 0, 600], (n, 1)), expression=np.zeros((n, 3), np.float32),
                identity=np.zeros(5, np.float32), landmarks=np.zeros((n, 68, 2), np.float32),
                expression_names=["a", "b", "c"], model_version=model.load("tracking").version,
                meta={"facecore_version": facecore.__version__})
    base.update(kw)
    return Track(**base)


@pytest.fixture(scope="module")
def real_track(tmp_path_factory, samples):
    """carphone frames 0-15 tracked in-process (a real TRACK.npz)."""
    from facecore.track.driver import track_video

    d = tmp_path_factory.mktemp("real")
    frames, fps = _carphone(samples, 16)
    video = _write_video(d / "clip.avi", frames, fps)
    return track_video(video).save(d / "clip.npz")


def _err(capsys):
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip()]
    return lines[-1] if lines else ""


# --------------------------------------------------------------------------------- the shared output helper

def test_atomic_output_keeps_the_old_file_on_failure_and_leaves_no_temporary(tmp_path):
    out = tmp_path / "take.fap"
    out.write_text("previous take\n")
    with pytest.raises(RuntimeError):
        with paths.atomic_output(out) as tmp:
            assert tmp.parent == out.parent and tmp.suffix == ".fap" and tmp != out
            tmp.write_text("half writ")
            raise RuntimeError("the writer failed")
    assert out.read_text() == "previous take\n" and os.listdir(tmp_path) == ["take.fap"]
    paths.atomic_write(out, "new take\n")
    assert out.read_text() == "new take\n" and os.listdir(tmp_path) == ["take.fap"]
    with pytest.raises(UnicodeEncodeError):  # encoding fails before anything is written
        paths.atomic_write(out, "café", encoding="ascii")
    assert out.read_text() == "new take\n"


def test_check_outputs_refuses_inputs_links_folders_and_file_parents(tmp_path):
    video = tmp_path / "in.mp4"
    video.write_bytes(b"x")
    link = tmp_path / "link.mp4"
    link.symlink_to(video)
    for outs, match in [({"-o": video}, "would overwrite the video"),
                        ({"-o": tmp_path / "." / "in.mp4"}, "would overwrite the video"),
                        ({"-o": link}, "would overwrite the video"),
                        ({"-o": tmp_path}, "is a folder"),
                        ({"-o": str(tmp_path / "new") + "/"}, "is a folder"),
                        ({"-o": video / "x.npz"}, "is a file, not a folder"),
                        ({"-o": tmp_path / "a.npz", "--json": tmp_path / "a.npz"}, "are the same file")]:
        with pytest.raises(paths.OutputError, match=match):
            paths.check_outputs(outs, {"the video": video})
    paths.check_outputs({"-o": tmp_path / "a.npz", "--json": tmp_path / "a.json"}, {"the video": video})
    assert paths.is_inside(tmp_path / "out" / "avatar.blend", tmp_path / "out")
    assert not paths.is_inside(tmp_path / "outside.blend", tmp_path / "out")


# --------------------------------------------------------------------------------- item 1: stale track cache

@pytest.mark.slow
def test_item1_retarget_track_cache_is_keyed_on_video_settings_and_version(tmp_path, samples, monkeypatch):
    """``retarget A.mp4 --out take.blend`` then ``retarget B.mp4 --out take.blend`` reused A's track."""
    from facecore.cli import retarget

    frames, fps = _carphone(samples, 60)
    a = _write_video(tmp_path / "A.mp4", frames[:4], fps)
    b = _write_video(tmp_path / "B.mp4", frames[50:54], fps)
    cache = tmp_path / "take.track.npz"
    calls = []
    real = retarget.run_tracker
    monkeypatch.setattr(retarget, "run_tracker", lambda cmd: calls.append(cmd) or real(cmd))
    ta = retarget.video_tracker(cache, ["--end", "3"])(a)
    assert ta.video == str(a) and ta.meta["video_sha256"] == paths.sha256_file(a) and len(calls) == 1
    tb = retarget.video_tracker(cache, ["--end", "3"])(b)  # the same cache path, another video
    assert len(calls) == 2 and tb.video == str(b) and tb.meta["video_sha256"] == paths.sha256_file(b)
    assert not np.allclose(ta.landmarks, tb.landmarks, equal_nan=True)
    again = retarget.video_tracker(cache, ["--end", "3"])(b)  # unchanged: reused, not re-tracked
    assert len(calls) == 2 and np.array_equal(again.landmarks, tb.landmarks, equal_nan=True)
    retarget.video_tracker(cache, ["--end", "2"])(b)  # other tracker settings: re-tracked
    assert len(calls) == 3 and Track.load(cache).n_frames == 2
    b.write_bytes(a.read_bytes())  # same name, other content (mtime tricks do not matter)
    os.utime(b, (0, 0))
    assert retarget.video_tracker(cache, ["--end", "2"])(b).meta["video_sha256"] == paths.sha256_file(a)
    assert len(calls) == 4
    t = Track.load(cache)
    settings = t.meta["settings"]
    assert settings["end"] == 2 and settings["config"]["use_silhouette"] is True
    assert t.made_from(paths.sha256_file(b), settings)
    t.meta["facecore_version"] = "0.0.1"  # made by another facecore version: not reused
    assert not t.made_from(paths.sha256_file(b), settings)


# --------------------------------------------------------------------------------- item 3: inputs overwritten

@pytest.mark.parametrize("argv, match", [
    (["track", "{d}/in.mp4", "-o", "{d}/t.npz", "--overlay", "{d}/in.mp4"], "--overlay would overwrite the video"),
    (["track", "{d}/in.mp4", "-o", "{d}/t.npz", "--json", "{d}/t.npz"], "-o and --json are the same file"),
    (["track", "{d}/in.mp4", "-o", "{d}/in.mp4"], "-o must name a .npz"),
    (["fap", "{d}/c.fap", "-o", "{d}/c.fap"], "-o would overwrite the input"),
    (["fap", "{d}/c.fap", "-o", "{d}/./sub/../c.fap"], "-o would overwrite the input"),
    (["fap", "{d}/c.csv", "-o", "{d}/c.fap", "--csv"], "--csv would overwrite the input"),
    (["retarget", "{d}/c.fap", "--avatar", "{d}/X.blend", "--out", "{d}/X.blend"], "--out would overwrite --avatar"),
    (["retarget", "{d}/c.fap", "--avatar", "{d}/X.blend", "--out", "{d}/o.blend", "--report", "{d}/c.fap"],
     "--report would overwrite the input"),
    (["retarget", "{d}/c.fap", "--avatar", "{d}/X.blend", "--out", "{d}/o.blend", "--mapping", "{d}/m.json",
      "--save-mapping", "{d}/m.json"], "--save-mapping would overwrite --mapping"),
    (["demo", "--out", "{d}", "--video", "{d}/track.npz"], "would overwrite --video"),
])
def test_item3_an_input_is_never_overwritten(argv, match, tmp_path, capsys):
    (tmp_path / "sub").mkdir()
    files = {"in.mp4": b"not really a video", "c.fap": b"2.1 c 25 0\n", "c.csv": b"# facecore fap csv 1\n",
             "X.blend": b"BLENDER-v500 avatar", "track.npz": b"a track", "m.json": b"{}"}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    assert cli([a.format(d=tmp_path) for a in argv]) == 2
    assert match in _err(capsys)
    for name, data in files.items():
        assert (tmp_path / name).read_bytes() == data, name


# --------------------------------------------------------------------------------- item 4: café.npz

def test_item4_non_ascii_name_and_no_truncation(real_track, tmp_path, capsys):
    cafe = tmp_path / "café.npz"
    cafe.write_bytes(Path(real_track).read_bytes())
    existing = tmp_path / "existing.fap"
    existing.write_text("the previous take\n")
    assert cli(["fap", str(cafe), "-o", str(existing), "--quiet"]) == 0
    head = existing.read_text(encoding="ascii").splitlines()[0].split()
    assert head[:2] == ["2.1", "cafe"] and int(head[3]) == 16
    clip = fapfile.read_fap(existing)
    assert clip.n_frames == 16 and clip.mask.any()
    # a writer that fails half-way leaves the previous file as it was
    before = existing.read_bytes()
    clip.values[3, clip.mask[3].argmax()] = np.nan
    with pytest.raises(fapfile.FapFileError, match="frame 3"):
        fapfile.write_fap(clip, existing)
    assert existing.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["café.npz", "existing.fap"]


# --------------------------------------------------------------------------------- item 5: tracebacks

def test_item5_track_output_errors_before_tracking(tmp_path, samples, capsys):
    video = samples("carphone")
    (tmp_path / "file.mp4").write_bytes(b"x")
    for out, match in [(f"{tmp_path}/", "-o must name a .npz"), (f"{tmp_path}/d.npz/", "is a folder"),
                       (f"{tmp_path}/file.mp4/x.npz", "file.mp4 is a file, not a folder")]:
        assert cli(["track", str(video), "-o", out, "--quiet"]) == 2
        assert match in _err(capsys)
    assert sorted(os.listdir(tmp_path)) == ["file.mp4"]  # no *.part.npz left


@pytest.mark.parametrize("change, match", [
    ({"fps": "25"}, "'fps' must be a number, got '25'"),
    ({"width": "abc"}, "'width' must be an integer"),
    ({"fps": 1e12}, "'fps' 1000000000000.0 is outside 1..1000"),
    ({"focal_px": -3.0}, "focal_px"),
    ({"video": 7}, "'video' must be a string"),
    ({"meta": [1, 2]}, "'meta' must be an object"),
    ({"principal_point": "centre"}, "principal_point"),
    ({"expression_names": [1, 2, 3]}, "expression_names"),
])
def test_item5_track_header_of_the_wrong_type(change, match, tmp_path, capsys):
    p = _synthetic_track().save(tmp_path / "t.npz")
    with np.load(p) as z:
        data = {k: z[k] for k in z.files}
    header = json.loads(bytes(data["header_json"]).decode())
    header.update(change)
    data["header_json"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    np.savez(p, **data)
    with pytest.raises(TrackFileError, match="t.npz") as e:
        Track.load(p)
    assert match in str(e.value)
    assert cli(["fap", str(p), "-o", str(tmp_path / "c.fap")]) == 2
    assert match in _err(capsys) and not (tmp_path / "c.fap").exists()


def test_item5_huge_coefficients_and_deep_json(tmp_path, capsys):
    t = _synthetic_track()
    t.expression[2, 1] = 1e30
    with pytest.raises(TrackFileError, match=r"'expression' at frame 2 is out of range"):
        t.save(tmp_path / "t.npz")
    deep = tmp_path / "deep.json"
    deep.write_text('{"facecore_mapping": 1, "comment": ' + "[" * 100000 + "]" * 100000 + "}")
    with pytest.raises(M.MappingError, match="deep.json: not valid JSON"):
        M.load_json(deep)
    deep_clip = tmp_path / "deep_clip.json"
    deep_clip.write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(fapfile.FapFileError, match="deep_clip.json"):
        fapfile.read(deep_clip)


def test_item5_fap_at_1e12_fps_is_refused_by_name(tmp_path, capsys):
    p = tmp_path / "fast.fap"
    p.write_text("2.1 fast 1e12 1\n" + " ".join(["0"] * 68) + "\n0\n")
    with pytest.raises(fapfile.FapFileError, match=r"fast.fap:1: frame rate .* outside 1..1000"):
        fapfile.read(p)


@pytest.mark.blender
def test_item5_item6_scene_rate_of_a_clip():
    """fps / fps_base is the clip's rate (12.5 fps used to become 13/1.001); rates outside 1..1000 are refused."""
    pytest.importorskip("bpy")
    from facecore_blender.pipeline import scene_fps

    assert scene_fps(25.0) == (25, 1.0) and scene_fps(30000 / 1001) == (30, 1.001)
    n, base = scene_fps(12.5)
    assert abs(n / base - 12.5) < 1e-9
    for bad in (0.42, 1e-9, 1e12, float("nan")):
        with pytest.raises(ValueError, match="outside 1..1000"):
            scene_fps(bad)


# --------------------------------------------------------------------------------- item 6: silent nonsense

def test_item6_mapping_gains_that_overflow(tmp_path):
    from facecore.fap.clip import N_FAPS, FapClip

    doc = {"facecore_mapping": 1, "channels": [{"source": "fap_units.open_jaw", "key": "jaw", "gain": 1e308}]}
    with pytest.raises(M.MappingError, match=r"channels\[0\]\.gain: 1e\+308 is out of range"):
        M.parse(doc, "m.json")
    doc["channels"][0]["gain"] = 1e6
    m = M.parse(doc, "m.json")
    values = np.zeros((3, N_FAPS))
    values[:, 2] = [0.0, 1e300, 5.0]
    clip = FapClip(name="c", fps=25.0, frames=np.arange(3), values=values, mask=np.ones((3, N_FAPS), bool))
    with pytest.raises(M.MappingError, match="'key:jaw' is not finite at clip frame 1"):
        m.evaluate(clip, options=M.Options(gain=1e6))
    values[1, 2] = 1.0
    ev = m.evaluate(clip)
    assert np.isfinite(ev.channels["key:jaw"]).all()


def test_item6_video_without_a_usable_frame_rate(tmp_path, capsys):
    """A container whose frame durations are 0 reads as 0.42 fps; it used to set the scene to 1/1.001 fps."""
    p = tmp_path / "slow.mp4"
    w = cv2.VideoWriter(str(p), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"mp4v"), 0.42, (64, 48))
    for i in range(4):
        w.write(np.full((48, 64, 3), 40 * i, np.uint8))
    w.release()
    with fvideo.open(p) as v:
        assert abs(v.declared_fps - 0.42) < 1e-6 and np.isnan(v.fps)
        with pytest.raises(fvideo.VideoError, match="slow.mp4: the container declares 0.42 frames/s"):
            v.require_fps()
    assert cli(["track", str(p), "-o", str(tmp_path / "t.npz"), "--quiet"]) == 2
    assert "slow.mp4: the container declares 0.42 frames/s" in _err(capsys)
    assert cli(["track", str(p), "-o", str(tmp_path / "t.npz"), "--quiet", "--fps", "25"]) == 0
    t = Track.load(tmp_path / "t.npz")
    assert t.fps == 25.0 and np.allclose(t.time, t.frame / 25.0) and t.meta["settings"]["fps"] == 25.0
    assert cli(["track", str(p), "-o", str(tmp_path / "u.npz"), "--fps", "1e-9"]) == 2
    assert "--fps 1e-09: must be within 1..1000" in _err(capsys)


def test_item6_fap_rates_and_frame_numbers(tmp_path):
    mask = " ".join(["0"] * 68)
    slow = tmp_path / "slow.fap"
    slow.write_text(f"2.1 slow 1e-9 1\n{mask}\n0\n")
    with pytest.raises(fapfile.FapFileError, match="slow.fap:1: frame rate"):
        fapfile.read(slow)
    with pytest.raises(TrackFileError, match=r"t.npz: frame 0 \(entry 1\): frame numbers must be"):
        _synthetic_track(frame=np.zeros(4, np.int64)).save(tmp_path / "t.npz")
    doc = fapfile.to_json_dict(fapfile.parse_fap(f"2.1 c 25 2\n{mask}\n0\n{mask}\n1\n"))
    doc["frames"] = [0, 0]
    (tmp_path / "c.json").write_text(json.dumps(doc))
    with pytest.raises(fapfile.FapFileError, match="c.json: frame 0: frame numbers must be"):
        fapfile.read(tmp_path / "c.json")


# --------------------------------------------------------------------------------- item 9: memory

def test_item9_streamed_track_equals_the_per_frame_results(samples, tmp_path):
    """track_to_file spools each frame's values to disk in chunks and assembles the TRACK.npz at the end: the file
    holds exactly what the tracker returned frame by frame (chunk boundaries included), and nothing is at -o
    (and no spool is left) when tracking fails part way."""
    from facecore.track import driver
    from facecore.track.trackfile import TrackWriter, columns
    from facecore.track.tracker import Tracker

    frames, fps = _carphone(samples, 12)
    video = _write_video(tmp_path / "c.avi", frames, fps)
    with fvideo.open(video) as v:
        decoded = list(v)
    tr = Tracker(frames[0].shape[1], frames[0].shape[0])
    results = [tr.process(f) for f in decoded]
    # the reference: the per-frame results assembled in memory, column by column
    rows = [driver.frame_values(r) for r in results]
    arrays = {k: np.array([row[k] for row in rows], dt).reshape((len(rows),) + shape)
              for k, (shape, dt) in columns(tr.model.k_exp).items()}
    listed = Track(**driver._header(str(video), fps, frames[0].shape[1], frames[0].shape[0], tr),
                   identity=np.asarray(tr.identity, np.float32), meta={}, **arrays)
    summary = driver.track_to_file(video, tmp_path / "s.npz")
    streamed = Track.load(summary.path)
    assert summary.n_frames == 12 and summary.n_usable == int(listed.usable().sum())
    for name in ("frame", "time", "status", "confidence", "quaternion", "rotation_deg", "translation", "expression",
                 "landmarks", "n_semantic", "n_silhouette", "n_interest", "identity"):
        a, b = getattr(streamed, name), getattr(listed, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    # chunks of 5, 5, 2 give the same file content as one chunk
    head = driver._header(video, fps, frames[0].shape[1], frames[0].shape[0], tr)
    with TrackWriter(tmp_path / "k.npz", chunk=5, **head) as w:
        for r in results:
            w.append(driver.frame_values(r))
        w.close(tr.identity, {"x": 1})
    k = Track.load(tmp_path / "k.npz")
    assert k.meta == {"x": 1} and k.principal_point == listed.principal_point
    assert all(np.array_equal(getattr(k, n), getattr(listed, n), equal_nan=True) for n in ("frame", "landmarks"))
    # a frame number that goes back across a chunk boundary is refused, naming the file and the frame
    with pytest.raises(TrackFileError, match=r"bad.npz: frame 3 \(entry 5\): frame numbers must"):
        with TrackWriter(tmp_path / "bad.npz", chunk=5, **head) as w:
            for i, r in enumerate(results[:8]):
                w.append({**driver.frame_values(r), "frame": i if i < 5 else i - 2})
            w.close(tr.identity)
    # the spool has no name in the folder while tracking (so a process killed part way, even by SIGKILL, leaves
    # nothing), and a failure part way (here the progress callback) leaves the old -o untouched
    (tmp_path / "old.npz").write_bytes(b"previous")
    during = []

    def stop(done, total):
        during.append(sorted(p.name for p in tmp_path.iterdir()))
        if done == 7:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        driver.track_to_file(video, tmp_path / "old.npz", progress=stop)
    assert (tmp_path / "old.npz").read_bytes() == b"previous"
    assert during[-1] == sorted(p.name for p in tmp_path.iterdir()) == ["c.avi", "k.npz", "old.npz", "s.npz"]


# --------------------------------------------------------------------------------- item 10: two faces

def _two_faces(im, big_right=True):
    """A 400x200 picture with the frame at full size and at 0.7x (the larger on the right by default)."""
    c = np.full((200, 400, 3), 90, np.uint8)
    small = cv2.resize(im, None, fx=0.7, fy=0.7, interpolation=cv2.INTER_AREA)
    big_x, small_x = (220, 10) if big_right else (0, 260)
    c[28:28 + im.shape[0], big_x:big_x + im.shape[1]] = im
    c[60:60 + small.shape[0], small_x:small_x + small.shape[1]] = small
    return c, big_x


def test_item10_two_faces_the_largest_is_followed_and_the_track_says_so(samples, tmp_path, capsys):
    from facecore.retarget import inputs

    frames, fps = _carphone(samples, 8)
    pics = [_two_faces(f)[0] for f in frames]
    big_x = _two_faces(frames[0])[1]
    video = _write_video(tmp_path / "two.avi", pics, fps)
    out = tmp_path / "two.npz"
    assert cli(["track", str(video), "-o", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "two.avi: warning: 2 faces in view at frame 0: following the largest face" in err
    assert err.count("faces in view") == 1
    t = Track.load(out)
    assert t.meta["faces"]["max_in_view"] == 2 and t.meta["faces"]["first_frame"] == 0
    ok = t.usable()
    assert ok.sum() >= 6
    # the landmarks lie on the larger face (x 220..396), not on the smaller one (x 10..133)
    xs = t.landmarks[ok][:, :, 0]
    assert (xs > big_x).all() and (xs < big_x + frames[0].shape[1]).all()
    info = inputs.load(out)
    assert any("2 faces in view" in n for n in info.notes) and info.stats()["faces_in_view"]["max_in_view"] == 2
    # one face: no flag, no warning
    single = _write_video(tmp_path / "one.avi", frames, fps)
    assert cli(["track", str(single), "-o", str(tmp_path / "one.npz"), "--quiet"]) == 0
    assert "faces in view" not in capsys.readouterr().err
    assert "faces" not in Track.load(tmp_path / "one.npz").meta


def _second_face_enters(samples, n: int, enters: int | None):
    """Real frames composited with known truth: carphone (176x144) on the left of a 400x150 picture for all ``n``
    frames; from frame ``enters`` on, cap13 at 0.4x (a smaller face) on the right (None: never)."""
    frames, fps = _carphone(samples, n)
    with fvideo.open(samples("cap13")) as v:
        other = [cv2.resize(f.image, None, fx=0.4, fy=0.4, interpolation=cv2.INTER_AREA) for f, _ in zip(v, range(n))]
    pics = []
    for i, f in enumerate(frames):
        c = np.full((150, 400, 3), 90, np.uint8)
        c[3:147, 4:180] = f
        if enters is not None and i >= enters:
            c[:other[i].shape[0], 220:220 + other[i].shape[1]] = other[i]
        pics.append(c)
    return pics, fps


def test_item10_a_face_entering_mid_track_is_noticed_within_detect_every_frames(samples, tmp_path, capsys):
    """The detector runs at initialisation only; the clip driver runs it every DETECT_EVERY tracked frames, so a
    second face that comes into view at frame 2 is reported once, with the frame it was seen at, in the warning
    and the header, and the tracker stays on the face it started on (left, x < 180)."""
    from facecore.track.driver import DETECT_EVERY

    enters = 2
    pics, fps = _second_face_enters(samples, DETECT_EVERY + 8, enters)
    video = _write_video(tmp_path / "enter.avi", pics, fps)
    out = tmp_path / "enter.npz"
    assert cli(["track", str(video), "-o", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.count("faces in view") == 1, err
    t = Track.load(out)
    f = t.meta["faces"]
    # the tracker detects at frame 0 only, then tracks: the driver's detection DETECT_EVERY frames later sees it
    assert f["first_frame"] == DETECT_EVERY and f["max_in_view"] == 2
    assert f"enter.avi: warning: 2 faces in view at frame {f['first_frame']}: following" in err
    assert f["detect_every"] == DETECT_EVERY and len(f["boxes"]) == 2
    followed, other = f["followed_box"], [b for b in f["boxes"] if b != f["followed_box"]][0]
    assert followed[2] < 180 and other[0] > 220  # the followed box is the left face, the other the entering one
    ok = t.usable()
    assert ok.sum() >= len(pics) - 4
    assert (t.landmarks[ok][:, :, 0] < 180).all()
    # the same clip without the second face: the periodic detection finds nothing more
    pics1, _ = _second_face_enters(samples, DETECT_EVERY + 8, None)
    assert cli(["track", str(_write_video(tmp_path / "one.avi", pics1, fps)), "-o", str(tmp_path / "one.npz"),
                "--quiet"]) == 0
    assert "faces in view" not in capsys.readouterr().err and "faces" not in Track.load(tmp_path / "one.npz").meta


# --------------------------------------------------------------------------------- item 11: .blend scripts

def test_item11_avatar_blend_scripts_never_run(tmp_path, bpy_clean):
    """A .blend from someone else with an auto-run text block: opened as an avatar, the script does not run even
    with auto-run enabled in the preferences (the control open with use_scripts=True runs it)."""
    import bpy

    from facecore_blender import pipeline

    marker = tmp_path / "ran"
    t = bpy.data.texts.new("autorun.py")
    t.write(f"open({str(marker)!r}, 'w').write('ran')\n")
    t.use_module = True
    evil = tmp_path / "evil.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(evil))
    prefs = bpy.context.preferences.filepaths
    saved = prefs.use_scripts_auto_execute
    prefs.use_scripts_auto_execute = True
    try:
        pipeline.open_avatar(evil)
        assert not marker.exists()
        bpy.ops.wm.open_mainfile(filepath=str(evil), load_ui=False, use_scripts=True)
        assert marker.exists()
    finally:
        prefs.use_scripts_auto_execute = saved
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)


# --------------------------------------------------------------------------------- item 3: .gltf export

def test_item3_gltf_export_is_atomic(tmp_path, bpy_clean, monkeypatch):
    """``.gltf`` (JSON + .bin side file) is staged beside the output and moved into place: the file and its
    buffer appear together, no staging is left, and a failing export leaves the existing .gltf untouched."""
    import bpy

    from facecore_blender import pipeline

    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    for f, x in ((1, 0.0), (10, 2.0)):
        cube.location.x = x
        cube.keyframe_insert("location", frame=f)
    out = tmp_path / "o.gltf"
    assert pipeline.export(out) == out.resolve()
    doc = json.loads(out.read_text())
    uris = [b["uri"] for b in doc["buffers"]]
    assert uris == ["o.bin"] and (tmp_path / "o.bin").stat().st_size > 100
    assert doc.get("animations")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.bin", "o.gltf"]
    before = out.read_bytes(), (tmp_path / "o.bin").read_bytes()

    class Boom(RuntimeError):
        pass

    def failing(filepath, **kw):  # writes part of the output, then fails like an exporter error
        Path(filepath).write_text("{")
        raise Boom("exporter failed")

    from types import SimpleNamespace

    monkeypatch.setattr(pipeline, "bpy", SimpleNamespace(ops=SimpleNamespace(
        export_scene=SimpleNamespace(gltf=failing))))
    with pytest.raises(Boom):
        pipeline.export(out)
    assert (out.read_bytes(), (tmp_path / "o.bin").read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.bin", "o.gltf"]
