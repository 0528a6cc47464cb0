"""The demo avatar's FAP keys keep the face whole (issue 12 item 5), measured on the meshes Blender evaluates.

Criterion: ``facecore.retarget.avatar_spec.GeometryCheck`` (head frame, mm): no flipped head triangle and every
principal stretch within [STRETCH_MIN, STRETCH_MAX] outside the folds the model's own expression targets make;
no lip or lid-margin vertex torn from its neighbours (TEAR_MAX); lash roots on the lid margin, no skin sinking
into an eyeball, the lower teeth and tongue following the jaw point 2.1, eyeballs and upper teeth still, no tooth
or tongue vertex in front of the lips or below the chin skin. Checked on

* all keys at 0: the rest mesh, exactly (neutral = rest), on the head and every helper;
* every FAP key at both ends of the range it was built for (``facecore_fap_ranges`` on the head), in the key basis
  the head declares (``facecore_key_basis``: ``jaw_relative``, the lower lip carried by open_jaw);
* the key values the FAP mapping gives for a real clip (carphone, tracked with the defaults, ``facecore fap``), and
  that those mixes are the face the FDT gives for the clip's FAPs (``sum_i f_i field_i``), as with plain keys.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from facecore import fdt as ffdt
from facecore import model as fm
from facecore.retarget import avatar_spec as S
from facecore.retarget import keybasis as KB


@pytest.fixture(scope="module")
def model():
    return fm.load()


@pytest.fixture(scope="module")
def check(model):
    return S.GeometryCheck(model)


@pytest.fixture
def avatar(bpy_clean, model):
    from facecore_blender import avatar as A

    res = A.build_demo_avatar(bpy_clean.context.scene, synthetic=False)
    assert res.source.startswith("model"), res.source
    return res


def _evaluate(bpy, res, values: dict):
    """Head (V,3) and helpers {name: (n,3)} in head-frame mm with the shape keys ``values`` (others 0)."""
    from facecore_blender.render import set_keys

    set_keys(res.parts, values)
    dg = bpy.context.evaluated_depsgraph_get()
    dg.update()
    out = {}
    for ob in res.parts:
        me = ob.evaluated_get(dg).to_mesh()
        co = np.empty(3 * len(me.vertices), np.float32)
        me.vertices.foreach_get("co", co)
        out[ob.name.removeprefix("facecore_")] = S.from_blender(co.reshape(-1, 3))
        ob.evaluated_get(dg).to_mesh_clear()
    return out.pop("head"), out


def _ranges(res):
    return {int(k): tuple(v) for k, v in json.loads(res.mesh["facecore_fap_ranges"]).items()}


def _basis(res):
    return KB.KeyBasis.from_json(res.mesh.get(KB.PROP))


def _clip_keys(res, clip) -> dict:
    """{key name: (F,) value} the default FAP mapping gives the avatar's keys for ``clip`` (NaN -> 0), in the
    avatar's key basis."""
    from facecore.retarget import mapping

    ranges = _ranges(res)
    ev = mapping.preset("fap", ranges, _basis(res)).evaluate(clip, ranges)
    return {ch[4:]: np.nan_to_num(v) for ch, v in ev.channels.items() if ch.startswith("key:")}


def test_neutral_is_the_rest_mesh(bpy_clean, avatar, model):
    head, helpers = _evaluate(bpy_clean, avatar, {})
    assert np.abs(head - model.mean).max() < 1e-3  # float32 metres in Blender
    for name, (v, _) in model.helpers.items():
        assert np.abs(helpers[name] - v).max() < 1e-3, name
    kb = avatar.mesh.data.shape_keys.key_blocks
    assert kb[0].name == "Basis" and all(k.relative_key.name == "Basis" for k in kb)


def test_every_fap_key_at_its_range_ends_keeps_the_face_whole(bpy_clean, avatar, check, model):
    f = ffdt.load()
    ranges = _ranges(avatar)
    kb = avatar.mesh.data.shape_keys.key_blocks
    assert set(ranges) == set(int(k) for k in f.fap_ids)
    ids = [int(k) for k in f.fap_ids]
    basis = _basis(avatar)
    assert basis == KB.jaw_relative(ids)
    fields = basis.key_fields(ids, f.basis)
    bad, checked = [], 0
    for k, (lo, hi) in sorted(ranges.items()):
        name = ffdt.fap_name(k)
        # the keys are the basis' fields: value 1 = the field at the upper bound, slider_min = lower / upper
        assert kb[name].slider_max == 1.0 and kb[name].slider_min == pytest.approx(min(0.0, lo / hi), abs=1e-6)
        for value, fap in ((1.0, hi), (lo / hi, lo)):
            if fap == 0:
                continue
            head, helpers = _evaluate(bpy_clean, avatar, {name: value})
            want = model.mean + fap * fields[ids.index(k)]
            assert np.abs(head - want).max() < 1e-3 + 1e-6 * abs(fap), name
            fails = check.failures(check.measure(head, helpers))
            checked += 1
            if fails:
                bad.append((k, fap, fails))
    assert checked >= 96 and not bad, bad
    # the ranges are not shrunk to nothing: every key moves its feature point by at least 2 mm at one end
    # (eyelids: the upper lid closes to 95 % of the lid opening IRISD0)
    for k, (lo, hi) in ranges.items():
        i = f.index(k)
        assert max(abs(lo), hi) * f.fapu_mm()[i] >= 2.0, k
    for k in (19, 20):
        assert ranges[k][1] >= 0.95 * 1024


def test_lower_lip_keys_alone_at_the_jaw_travel(bpy_clean, avatar, check, model):
    """The jaw-relative keys: open_jaw alone at its upper end opens the mouth (the lower lip, inner and outer, goes
    down with the chin point 2.1, the upper lip stays) and is whole; each lower-lip key alone at its downward end is
    whole and moves its own feature point down; an outer lower-lip key takes its inner lip point along."""
    ranges = _ranges(avatar)
    lo3, hi3 = ranges[3]
    head, helpers = _evaluate(bpy_clean, avatar, {"open_jaw": 1.0})
    assert not check.failures(check.measure(head, helpers))
    d = {p: (model.fp(p, head) - model.fp(p))[1] for p in ("2.1", "2.2", "2.3", "8.2", "2.8", "8.7")}
    drop = hi3 * ffdt.load().fapu_mm()[ffdt.load().index(3)]
    assert d["2.1"] == pytest.approx(-drop, abs=0.05) and drop >= 10.0, d
    for p in ("2.3", "8.2", "2.8", "8.7"):
        assert d[p] == pytest.approx(-drop, abs=0.05), (p, d)
    assert abs(d["2.2"]) < 0.05, d
    fps = {5: "2.3", 10: "2.8", 11: "2.9", 52: "8.2", 57: "8.7", 58: "8.8"}
    inner_of = dict(zip(KB.LOWER_LIP_OUTER, KB.LOWER_LIP_INNER))
    bad = []
    for k in KB.LOWER_LIP:
        lo, hi = ranges[k]
        assert lo < 0, (k, lo)
        head, helpers = _evaluate(bpy_clean, avatar, {ffdt.fap_name(k): lo / hi})
        bad += [(k, x) for x in check.failures(check.measure(head, helpers))]
        own = (model.fp(fps[k], head) - model.fp(fps[k]))[1]
        assert own < -3.0, (k, own)
        if k in inner_of:
            assert (model.fp(fps[inner_of[k]], head) - model.fp(fps[inner_of[k]]))[1] == pytest.approx(own, abs=0.05)
    assert not bad, bad


def test_retarget_reads_the_key_basis_the_avatar_declares(bpy_clean, avatar):
    """The demo head declares ``jaw_relative``; the same head without the property (a third-party avatar with
    MPEG-4 FAP-named keys) is plain, its ``fap`` mapping keys = FAP / upper bound; an unreadable property is a
    one-line error naming the object."""
    from facecore_blender import pipeline

    assert pipeline.basis_for([avatar.mesh]).name == "jaw_relative"
    m = pipeline.resolve_mapping("fap", _ranges(avatar), pipeline.basis_for([avatar.mesh]))
    srcs = {c.key_name: c.sources for c in m.channels}
    assert [s for s, _ in srcs["raise_b_midlip_o"]] == ["fap_units.open_jaw", "fap_units.raise_b_midlip_o"]
    assert srcs["open_jaw"] == (("fap.open_jaw", 1.0),)
    del avatar.mesh[KB.PROP]
    assert pipeline.basis_for([avatar.mesh]) is KB.PLAIN
    m = pipeline.resolve_mapping("fap", _ranges(avatar), pipeline.basis_for([avatar.mesh]))
    assert all(len(c.sources) == 1 and c.sources[0][0].startswith("fap.") for c in m.channels)
    avatar.mesh[KB.PROP] = "{not json"
    with pytest.raises(pipeline.AvatarError, match="facecore_head.*facecore_key_basis"):
        pipeline.basis_for([avatar.mesh])


@pytest.fixture(scope="module")
def carphone_clip(tmp_path_factory, samples):
    """The FAP clip of carphone (all 120 frames) with the default settings, tracked in a subprocess."""
    from facecore.fap import estimate
    from facecore.track.trackfile import Track

    video = samples("carphone")
    out = tmp_path_factory.mktemp("carphone") / "track.npz"
    r = subprocess.run([sys.executable, "-m", "facecore", "track", str(video), "-o", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    clip, report = estimate.estimate(Track.load(out))
    clip.neutral_frames = report.neutral.frames  # rows of the frames the neutral was measured from (test only)
    return clip


@pytest.mark.slow
def test_real_clip_mixes_are_the_fdt_face(bpy_clean, avatar, model, carphone_clip):
    """The avatar's keys in its jaw-relative basis, at the mapping's key values for carphone, give the face the FDT
    gives for the clip's FAP values, mean + sum_i f_i field_i, to within 1e-4 mm (Blender's float32 metres) over the
    head and the helpers, on every frame where the converted keys (open_jaw, the lower lip) stay inside their ranges
    (at least 90 % of the frames); the keys that are not converted clamp to their ranges as plain keys do. On the
    other frames the face is that of the clamped key amounts (printed: how many frames, how far from the FDT face)."""
    f = ffdt.load()
    ids = [int(k) for k in f.fap_ids]
    ranges = _ranges(avatar)
    keys = _clip_keys(avatar, carphone_clip)
    vals = np.nan_to_num(np.stack([carphone_clip.fap(k) for k in ids], 1))
    basis = _basis(avatar)
    u = basis.key_amounts(ids, vals)
    lo = np.array([ranges[k][0] for k in ids])
    hi = np.array([ranges[k][1] for k in ids])
    moved = np.array([k in basis.moved() for k in ids])
    assert moved.sum() == 7
    within = ((u[:, moved] >= lo[moved] - 1e-6) & (u[:, moved] <= hi[moved] + 1e-6)).all(1)
    shown = np.where(moved, vals, np.clip(vals, lo, hi))  # what plain keys showed: the FDT face of these values
    fields = basis.key_fields(ids, f.basis)
    B = np.asarray(f.basis, np.float64)
    hb = {h: np.asarray(f.helper_basis[h], np.float64) for h in f.helper_basis}
    hk = {h: basis.key_fields(ids, v) for h, v in hb.items()}
    worst, clamped, off = 0.0, [], 0.0
    for fr in range(0, carphone_clip.n_frames, 3):
        head, helpers = _evaluate(bpy_clean, avatar, {n: float(v[fr]) for n, v in keys.items()})
        uc = np.clip(u[fr], lo, hi)
        got = [(head, model.mean + np.tensordot(uc, fields, axes=1))]
        got += [(helpers[h], v0 + np.tensordot(uc, hk[h], axes=1)) for h, (v0, _) in model.helpers.items()
                if h in helpers and h in hk]
        assert max(float(np.abs(a - b).max()) for a, b in got) < 1e-4, fr  # the keys are the basis' fields
        fdt_face = model.mean + np.tensordot(shown[fr], B, axes=1)
        if within[fr]:
            worst = max(worst, float(np.abs(head - fdt_face).max()))
            for h, (v0, _) in model.helpers.items():
                if h in helpers and h in hb:
                    worst = max(worst, float(np.abs(helpers[h] - (v0 + np.tensordot(shown[fr], hb[h], axes=1))).max()))
        else:
            clamped.append(fr)
            off = max(off, float(np.linalg.norm(head - fdt_face, axis=1).max()))
    print(f"\ncarphone mixes, jaw-relative keys vs the FDT face: largest difference {worst:.2e} mm on "
          f"{int(within.sum())} of {len(within)} frames; frames where a converted key clamps: "
          f"{np.flatnonzero(~within).tolist()} (up to {off:.2f} mm from the FDT face)")
    assert worst < 1e-4, worst
    assert within.mean() >= 0.9, np.flatnonzero(~within)


@pytest.mark.slow
def test_real_clip_mixes(bpy_clean, avatar, check, model, carphone_clip):
    """The mapping's key values for carphone: the helpers stay where they belong and no lip or lid vertex tears on
    every frame; the head's triangle criterion is met on most frames (see the xfail below for the rest)."""
    keys = _clip_keys(avatar, carphone_clip)
    assert len(keys) == len(_ranges(avatar))
    F = carphone_clip.n_frames
    reports = []
    for fr in range(0, F, 2):
        head, helpers = _evaluate(bpy_clean, avatar, {n: float(v[fr]) for n, v in keys.items()})
        reports.append(check.measure(head, helpers))
    worst = {k: max(r[k] for r in reports) for k in ("tear", "lash_mm", "eye_mm", "teeth_mm", "rigid_mm",
                                                      "mouth_out_mm")}
    assert worst["tear"] <= S.TEAR_MAX and worst["lash_mm"] <= S.LASH_MM and worst["eye_mm"] <= S.EYE_MM, worst
    assert worst["teeth_mm"] <= S.TEETH_MM and worst["rigid_mm"] <= S.RIGID_MM, worst
    assert worst["mouth_out_mm"] <= S.MOUTH_OUT_MM, worst
    whole = [not check.failures(r) for r in reports]
    assert np.mean(whole) >= 0.8, np.mean(whole)
    # the performer's mouth opens wide (frame 60): the avatar's does too (lower lip 2.3 at least 10 mm down)
    head, _ = _evaluate(bpy_clean, avatar, {n: float(v[60]) for n, v in keys.items()})
    assert (model.fp("2.3", head) - model.fp("2.3"))[1] < -10.0


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason="the default neutral ('rest', facecore.fap.neutral) averages the settled "
                   "frames closest to the resting face; on carphone, a talking clip without a still stretch, those "
                   "frames still move the avatar's lips by a few mm each (the first 10 frames, the old 'first' "
                   "neutral, are no longer the reference)")
def test_real_clip_resting_frames_give_the_rest_face(bpy_clean, avatar, model, carphone_clip):
    """The frames the neutral is measured from give the rest face back: the median over them of the largest vertex
    displacement is below 1 mm."""
    keys = _clip_keys(avatar, carphone_clip)
    rows = carphone_clip.neutral_frames
    moved = []
    for fr in rows:
        head, _ = _evaluate(bpy_clean, avatar, {n: float(v[fr]) for n, v in keys.items()})
        moved.append(np.linalg.norm(head - model.mean, axis=1).max())
    assert np.median(moved) < 1.0, moved


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="wide-open mouths: the FDT's open_jaw drops the chin straight down while the "
                   "tracked jaw swings down and back (carphone frame 108: 2.1 moves 9 mm back); the FAP fit makes up "
                   "for it with the inner lower lip 6 mm below the tracked one (2.3 -21.1 vs -14.7 mm, 8.2 -12.7 vs "
                   "-14.4), and the lower lip between them is squeezed to 9 % (frames 58-62, 108-116 of 120; the "
                   "compressed triangles lie on the outer lower lip by 8.2/8.7 and below it; the jaw-relative key "
                   "basis changes no mix's geometry). An open_jaw field whose value is 2.1's vertical displacement and "
                   "whose chin swings back along the jaw's arc (as the units move it, along the model's jawOpen path, "
                   "or on the rigid turn of the model's lower teeth) makes every mix whole, but that backward swing is "
                   "nearly the opposite of thrust_jaw's field (forward only), so the FAP solve and the ARKit "
                   "signatures trade the two: the ARKit table rebuilt from that FDT reads the model's own jaw and "
                   "lower-lip units worse (test_fap_arkit's mixture checks fail) and the fidelity benchmark loses "
                   "cap12's jawOpen slope and smile r")
def test_real_clip_mixes_every_frame_whole(bpy_clean, avatar, check, carphone_clip):
    keys = _clip_keys(avatar, carphone_clip)
    bad = []
    for fr in range(0, carphone_clip.n_frames, 2):
        head, helpers = _evaluate(bpy_clean, avatar, {n: float(v[fr]) for n, v in keys.items()})
        if check.failures(check.measure(head, helpers)):
            bad.append(fr)
    assert not bad, bad


@pytest.mark.slow
def test_cli_contact_sheet(tmp_path):
    """``facecore avatar --sheet``: one labelled tile per key end plus the neutral, 8 per row; a sheet path that is
    not a PNG is a one-line error, exit 2."""
    import cv2

    out, sheet = tmp_path / "avatar.blend", tmp_path / "keys.png"
    r = subprocess.run([sys.executable, "-m", "facecore", "avatar", "--out", str(out), "--sheet", str(sheet)],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    img = cv2.imread(str(sheet))
    f = ffdt.load()
    n_tiles = 1 + len(f.fap_ids) + int((f.ranges[:, 0] < 0).sum())  # every key has a negative end if the FDT's has
    rows = -(-n_tiles // 8)
    assert img.shape == (rows * 240, 8 * 240, 3)
    tiles = img.reshape(rows, 240, 8, 240, 3).swapaxes(1, 2).reshape(-1, 240, 240, 3)[:n_tiles]
    assert all(t[30:].std() > 5 for t in tiles)  # a rendered face, not an empty tile
    bad = subprocess.run([sys.executable, "-m", "facecore", "avatar", "--out", str(out), "--sheet",
                          str(tmp_path / "keys.jpg")], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "keys.jpg" in bad.stderr and "Traceback" not in bad.stderr
