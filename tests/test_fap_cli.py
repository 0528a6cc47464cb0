"""``facecore fap`` end to end on a synthetic track of the real head model with known events:
a jaw opening, a left blink and a smile at known frames must show up at those frames in the .fap
curves and in the ARKit weights; the plot, CSV and JSON are written; bad input gives clear errors."""

import json

import numpy as np
import pytest

from facecore.cli import main
from facecore.fap import fapfile
from facecore.track import pose
from facecore.track.trackfile import Track

pytest.importorskip("facecore.fdt", reason="facecore.fdt (the FAP table) is not in this build")

F = 100
EVENTS = {"jawOpen": (20, 40, 0.7), "eyeBlinkLeft": (50, 56, 1.0), "mouthSmileLeft": (65, 85, 0.8),
          "mouthSmileRight": (65, 85, 0.8)}


def _bump(a, b, h):
    x = np.zeros(F)
    t = np.arange(a, b)
    x[a:b] = h * np.sin(np.pi * (t - a + 0.5) / (b - a))
    return x


@pytest.fixture(scope="module")
def track_path(tmp_path_factory):
    from facecore import model as hm

    m = hm.load("full")
    K = len(m.exp_names)
    e = np.zeros((F, K), np.float32)
    for name, (a, b, h) in EVENTS.items():
        e[:, m.exp_index(name)] = _bump(a, b, h)
    rng = np.random.default_rng(0)
    e += np.abs(rng.normal(0, 0.005, e.shape)).astype(np.float32)  # tracking jitter
    yaw = np.where(np.arange(F) > 88, 12.0, 3.0)
    q = np.array([pose.euler_to_quat([2.0, y, 0.0]) for y in yaw])
    conf = np.full(F, 0.9, np.float32)
    conf[90:93] = 0.1  # untrusted stretch
    status = np.zeros(F, np.int8)
    status[90:93] = 1
    t = Track(video="synthetic.mp4", fps=25.0, width=640, height=480, focal_px=700.0, frame=np.arange(F),
              time=np.arange(F) / 25.0, status=status, confidence=conf, quaternion=q,
              rotation_deg=np.column_stack([np.full(F, 2.0), yaw, np.zeros(F)]), translation=np.zeros((F, 3)),
              expression=e, identity=np.zeros(len(m.id_sigma), np.float32), landmarks=np.zeros((F, 68, 2), np.float32),
              expression_names=list(m.exp_names))
    p = tmp_path_factory.mktemp("fapcli") / "synthetic.track.npz"
    t.save(p)
    return p


def test_events_appear_at_the_right_frames(track_path, tmp_path, capsys):
    out = tmp_path / "clip.fap"
    rc = main(["fap", str(track_path), "-o", str(out), "--csv", "--json", "--arkit", str(tmp_path / "ark.json"),
               "--plot", str(tmp_path / "clip.png"), "--neutral", "first"])
    assert rc == 0, capsys.readouterr().err
    clip = fapfile.read_fap(out)
    assert clip.n_frames == F
    jaw = clip.fap(3)
    assert 24 <= int(np.argmax(jaw)) <= 36 and jaw.max() > 200
    assert jaw[:15].max() < 0.1 * jaw.max() and jaw[45:].max() < 0.1 * jaw.max()
    mouth = clip.fap(5)  # lower lip goes down (negative) with the jaw
    assert mouth[20:40].min() < -200
    blink = clip.fap(19)
    assert 50 <= int(np.argmax(blink)) <= 58 and blink.max() > 400
    assert clip.fap(20)[48:60].max() < 0.5 * blink.max()  # the right eye stays open
    smile_l, smile_r = clip.fap(12), clip.fap(13)
    for s in (smile_l, smile_r):
        assert 68 <= int(np.argmax(s)) <= 84 and s.max() > 100
        assert s[:15].max() < 0.2 * s.max()
    yaw = clip.fap(49)
    assert abs(yaw[:80]).max() < 200  # relative to the neutral pose (3 deg yaw)
    assert abs(np.median(yaw[95:]) - np.radians(9.0) / 1e-5) < 800
    ark = json.loads((tmp_path / "ark.json").read_text())
    names = ark["names"]
    w = np.asarray(ark["weights"])
    assert 24 <= int(np.argmax(w[:, names.index("jawOpen")])) <= 36
    assert 50 <= int(np.argmax(w[:, names.index("eyeBlinkLeft")])) <= 58
    assert w[:, names.index("eyeBlinkLeft")].max() > 0.5
    assert 68 <= int(np.argmax(w[:, names.index("mouthSmileLeft")])) <= 84
    import cv2

    img = cv2.imread(str(tmp_path / "clip.png"))
    assert img is not None and img.shape[1] == 1600 and img.std() > 10
    assert (tmp_path / "clip.csv").is_file() and fapfile.read_json(tmp_path / "clip.json").n_frames == F
    assert "neutral: first: 10 frames 0..9" in capsys.readouterr().out


def test_default_neutral_is_the_resting_face_after_the_tracker_settled(track_path, tmp_path, capsys):
    """The track has no initialisation frame and no settings: row 0 stands for the initialisation, and the
    tracker's defaults say the identity and the landmark offsets are held from row id_frames + offset_frames on
    (all rows are good up to there); the rest neutral takes none of the frames before."""
    from facecore.fap import neutral
    from facecore.track.tracker import TrackerConfig

    assert main(["fap", str(track_path), "-o", str(tmp_path / "x.fap")]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("neutral: "))
    assert line.startswith("neutral: rest: ")
    start = TrackerConfig.id_frames + TrackerConfig.offset_frames
    assert neutral.settled_row(Track.load(track_path)) == start
    first, last = (int(v) for v in line.split(" frames ")[1].split(";")[0].split(".."))
    assert first >= start and last < F


def test_smoothing_off_and_gain(track_path, tmp_path):
    a, b = tmp_path / "a.fap", tmp_path / "b.fap"
    assert main(["fap", str(track_path), "-o", str(a), "--smooth", "off", "--quiet"]) == 0
    assert main(["fap", str(track_path), "-o", str(b), "--smooth", "off", "--gain", "open_jaw=2", "--quiet"]) == 0
    ja, jb = fapfile.read_fap(a).fap(3), fapfile.read_fap(b).fap(3)
    assert np.abs(jb - 2 * ja).max() <= 1.0  # integer rounding


@pytest.mark.parametrize("argv, msg", [
    (["-o", "x.txt"], "must be a .fap"),
    (["-o", "{tmp}/x.fap", "--neutral", "9:3"], "--neutral"),
    (["-o", "{tmp}/x.fap", "--smooth", "beta=x"], "--smooth"),
    (["-o", "{tmp}/x.fap", "--dead-zone", "open_jaw"], "FAP=VALUE"),
    (["-o", "{tmp}/x.fap", "--arkit", "{tmp}/a.json", "--arkit-names", "klingon"], "unknown scheme"),
])
def test_user_errors(track_path, tmp_path, capsys, argv, msg):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(["fap", str(track_path)] + argv) == 2
    assert msg in capsys.readouterr().err


def test_missing_and_corrupt_track(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    assert main(["fap", str(bad), "-o", str(tmp_path / "x.fap")]) == 2
    assert "bad.npz" in capsys.readouterr().err


def test_track_without_usable_frames(track_path, tmp_path, capsys):
    t = Track.load(track_path)
    t.confidence[:] = 0.0
    p = tmp_path / "lost.track.npz"
    t.save(p)
    assert main(["fap", str(p), "-o", str(tmp_path / "x.fap")]) == 2
    assert "no usable frame" in capsys.readouterr().err


def test_clip_input_is_filtered_mapped_and_plotted(tmp_path, capsys):
    # a .fap from elsewhere (the facts sheet's example, stretched to 40 frames with jitter)
    rng = np.random.default_rng(0)
    F = 40
    from facecore.fap.clip import N_FAPS, FapClip

    from facecore.fap import arkit

    doc = arkit.load_map()
    cols = [k - 1 for k in doc["fap_ids"]]
    v = np.zeros((F, N_FAPS))
    m = np.zeros((F, N_FAPS), bool)
    m[:, cols] = True
    v[10:30, cols] = 0.5 * np.asarray(doc["signatures"]["jawOpen"])  # a half jaw opening
    v[:, cols] += rng.normal(0, 10, (F, len(cols)))
    src = fapfile.write_fap(FapClip("other_tool", 25.0, np.arange(F), np.round(v), m), tmp_path / "in.fap")
    out = tmp_path / "out.fap"
    rc = main(["fap", str(src), "-o", str(out), "--smooth", "on", "--arkit", str(tmp_path / "a.json"),
               "--arkit-names", "arkit_raw", "--plot", str(tmp_path / "p.png")])
    assert rc == 0, capsys.readouterr().err
    a, b = fapfile.read_fap(src), fapfile.read_fap(out)
    from facecore.fap import filter as ffilter

    assert ffilter.jitter(b.fap(19)) < ffilter.jitter(a.fap(19))
    ark = json.loads((tmp_path / "a.json").read_text())
    assert "eyeBlink_L" in ark["names"] and ark["scheme"] == "arkit_raw"
    w = np.asarray(ark["weights"])[:, ark["names"].index("jawOpen")]
    assert abs(w[15:25].mean() - 0.5) < 0.15 and w[:8].mean() < 0.05
    assert (tmp_path / "p.png").is_file()
    # without --smooth a clip passes through unchanged, except that unidirectional FAPs are clamped at 0
    assert main(["fap", str(src), "-o", str(tmp_path / "same.fap"), "--quiet"]) == 0
    same = fapfile.read_fap(tmp_path / "same.fap")
    from facecore.fap import table

    for k in cols:
        want = a.values[:, k] if table.FAPS[k].bidirectional else np.maximum(a.values[:, k], 0)
        np.testing.assert_array_equal(same.values[:, k], want)
    assert main(["fap", str(src), "-o", str(tmp_path / "x.fap"), "--neutral", "auto"]) == 2
