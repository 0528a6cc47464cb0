"""ARKit names (spelling variants, scheme detection) and the FAP -> ARKit mapping table."""


import numpy as np
import pytest

from facecore.fap import arkit
from facecore.fap.clip import N_FAPS

SCHEMES = ["apple", "arkit_raw", "livelink", "snake", "blender"]


@pytest.mark.parametrize("scheme", SCHEMES)
def test_every_name_resolves_from_every_scheme(scheme):
    for n in arkit.NAMES:
        assert arkit.resolve(arkit.spell(n, scheme)) == n, (n, arkit.spell(n, scheme))


@pytest.mark.parametrize("name, canon", [
    ("eyeBlinkLeft", "eyeBlinkLeft"), ("eyeBlink_L", "eyeBlinkLeft"), ("EyeBlinkLeft", "eyeBlinkLeft"),
    ("eye_blink_left", "eyeBlinkLeft"), ("eyeBlink.L", "eyeBlinkLeft"), ("eyeBlinkL", "eyeBlinkLeft"),
    ("EYEBLINK_R", "eyeBlinkRight"), ("blendShape1.mouthSmile_R", "mouthSmileRight"),
    ("head:jawOpen", "jawOpen"), ("ARKit_cheekPuff", "cheekPuff"), (" mouthRollLower ", "mouthRollLower"),
    ("mouthRollUpper", "mouthRollUpper"), ("jawLeft", "jawLeft"), ("JawRight", "jawRight"),
    ("mouth_left", "mouthLeft"), ("tongue_out", "tongueOut"), ("Left_eyeBlink", "eyeBlinkLeft"),
    ("_neutral", None), ("Basis", None), ("browInnerUp_L", None), ("eyeBlink", None), ("", None),
    ("mouthSmile", None), ("open_jaw", None),
])
def test_resolve_examples(name, canon):
    assert arkit.resolve(name) == canon


def test_detect_scheme():
    for scheme in SCHEMES:
        names = ["Basis"] + [arkit.spell(n, scheme) for n in arkit.NAMES]
        rep = arkit.detect_scheme(names)
        assert rep.scheme == scheme, (scheme, rep.counts)
        assert rep.unmatched == ["Basis"] and not rep.missing
        assert rep.matched["eyeBlinkLeft"] == arkit.spell("eyeBlinkLeft", scheme)
    mp = arkit.detect_scheme(["_neutral"] + list(arkit.NAMES[:30]))
    assert mp.scheme == "mediapipe" and len(mp.missing) == 22
    mixed = arkit.detect_scheme([arkit.spell(n, s) for n, s in zip(arkit.NAMES, SCHEMES * 11)])
    assert mixed.scheme == "mixed"
    assert arkit.detect_scheme(["Key 1", "Basis"]).scheme == "none"


def test_mirror_names():
    assert arkit.mirror_names(["eyeBlinkLeft", "jawOpen", "mouthRight"]) == ["eyeBlinkRight", "jawOpen", "mouthLeft"]


def test_package_copy_is_the_fdt_table():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    assert (root / "fdt" / "arkit_map.json").read_bytes() == arkit.MAP_FILE.read_bytes()
    doc = arkit.load_map()
    assert doc["names"] == list(arkit.NAMES)
    assert set(doc["signatures"]) | set(doc["rules"]) == set(arkit.NAMES)
    ev = doc["evaluation"]
    assert ev["rms_weight_error"] < ev["rms_weight_error_alternative_displacement_fit"]


def _values(pairs):
    v = np.zeros((1, N_FAPS))
    m = np.zeros((1, N_FAPS), bool)
    for k, x in pairs.items():
        v[0, k - 1] = x
        m[0, k - 1] = True
    return v, m


def test_rules_for_gaze_and_tongue():
    mapper = arkit.ArkitMapper()
    w = mapper.weights(*_values({23: 26000.0, 26: -35000.0, 45: 2000.0}))[0]
    got = dict(zip(arkit.NAMES, w))
    assert got["eyeLookOutLeft"] == pytest.approx(0.5) and got["eyeLookInLeft"] == 0
    assert got["eyeLookUpRight"] == pytest.approx(1.0) and got["tongueOut"] == 1.0


def test_neutral_faps_give_zero_weights():
    doc = arkit.load_map()
    v, m = _values({k: 0.0 for k in doc["fap_ids"]})
    assert np.abs(arkit.ArkitMapper(doc).weights(v, m)).max() < 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("key", ["jawOpen", "eyeBlinkLeft", "eyeBlinkRight", "mouthSmileLeft",
                                 "mouthSmileRight", "browInnerUp", "mouthPucker", "browOuterUpLeft"])
def test_real_model_key_round_trip(key):
    """A single ARKit shape at 0.8 on the real model -> FAPs (FDT least squares) -> ARKit weights."""
    fdt = pytest.importorskip("facecore.fdt", reason="facecore.fdt (the FAP table) is not in this build")
    from facecore import model as hm
    from facecore.fap.solver import BoxLSQ

    m, f = hm.load("full"), fdt.load()
    n = len(f.fap_ids)
    s = BoxLSQ(np.asarray(f.basis, float).reshape(n, -1).T, f.ranges[:, 0], f.ranges[:, 1])
    d = 0.8 * np.asarray(m.exp_basis[m.exp_index(key)], float)
    a = s.solve(d, warm=False)
    vals = np.zeros((1, N_FAPS))
    vals[0, [int(i) - 1 for i in f.fap_ids]] = a
    mask = vals != 0
    mask[0, [int(i) - 1 for i in f.fap_ids]] = True
    w = dict(zip(arkit.NAMES, arkit.ArkitMapper().weights(vals, mask)[0]))
    assert max(w, key=w.get) == key, sorted(w.items(), key=lambda kv: -kv[1])[:4]
    assert abs(w[key] - 0.8) < 0.2
    mirror = arkit.mirror_names([key])[0]
    if mirror != key:
        assert w[mirror] < 0.2


@pytest.mark.slow
def test_table_matches_the_current_model_and_fdt():
    """The committed table was built from the packaged model and FDT (rebuild after changing them)."""
    pytest.importorskip("facecore.fdt", reason="facecore.fdt (the FAP table) is not in this build")
    from fdt import arkit_build

    fresh = arkit_build.build()
    doc = arkit.load_map()
    assert fresh["fap_ids"] == doc["fap_ids"], "run python -m fdt.arkit_build"
    for key, sig in doc["signatures"].items():
        diff = np.abs(np.asarray(fresh["signatures"][key]) - np.asarray(sig)).max()
        assert diff <= 2.0, f"{key}: signature changed by {diff:.1f} FAP units; run python -m fdt.arkit_build"
    assert fresh["rules"] == doc["rules"]
    assert list(fresh["extra_units"]) == list(doc["extra_units"]), "run python -m fdt.arkit_build"
    for unit, u in doc["extra_units"].items():
        diff = np.abs(np.asarray(fresh["extra_units"][unit]["signature"]) - np.asarray(u["signature"])).max()
        assert diff <= 2.0, f"{unit}: signature changed by {diff:.1f} FAP units; run python -m fdt.arkit_build"
    assert fresh["extra_ridge"] == doc["extra_ridge"]


def test_extra_units_read_mixtures_of_the_models_units_better():
    """The tracker fits faces with the model's mh:* units too: on synthetic mixtures of all its units (truth = their
    ARKit meanings) the table with extra units has the smaller weight error, and on mixtures of keys only it stays
    well below the displacement-fit alternative."""
    ev = arkit.load_map()["evaluation"]
    assert ev["model_units_rms_weight_error"] < ev["model_units_rms_weight_error_without_extra_units"]
    assert ev["rms_weight_error"] < 0.7 * ev["rms_weight_error_alternative_displacement_fit"]


@pytest.mark.slow
@pytest.mark.parametrize("unit,keys", [("mh:mouth-corner-puller", ("mouthSmileLeft", "mouthSmileRight")),
                                       ("mh:mouth-pursing", ("mouthPucker",)),
                                       ("mh:mouth-depression", ("mouthFrownLeft", "mouthFrownRight"))])
def test_model_units_read_as_what_they_do(unit, keys):
    """A MakeHuman unit alone at 0.6 on the real model -> FAPs (FDT least squares) -> ARKit weights reads as the
    keys its motion is made of (the zygomatic corner puller as a smile, not mouthPress; pursing as a pucker, not
    cheekPuff; the depressor as a frown, not noseSneer), left and right alike."""
    fdt = pytest.importorskip("facecore.fdt", reason="facecore.fdt (the FAP table) is not in this build")
    from facecore import model as hm
    from facecore.fap.solver import BoxLSQ

    m, f = hm.load("full"), fdt.load()
    n = len(f.fap_ids)
    s = BoxLSQ(np.asarray(f.basis, float).reshape(n, -1).T, f.ranges[:, 0], f.ranges[:, 1])
    a = s.solve(0.6 * np.asarray(m.exp_basis[m.exp_index(unit)], float), warm=False)
    vals = np.zeros((1, N_FAPS))
    cols = [int(i) - 1 for i in f.fap_ids]
    vals[0, cols] = a
    mask = np.zeros((1, N_FAPS), bool)
    mask[0, cols] = True
    w = dict(zip(arkit.NAMES, arkit.ArkitMapper().weights(vals, mask)[0]))
    top = sorted(w, key=w.get, reverse=True)[:len(keys)]
    assert set(top) == set(keys), sorted(w.items(), key=lambda kv: -kv[1])[:5]
    assert w[keys[0]] > 0.15
    if len(keys) == 2:
        assert abs(w[keys[0]] - w[keys[1]]) < 0.05


def test_antagonist_keys_do_not_co_activate():
    """Lower lids 5 % of their range down (tracker noise on an open eye) is no blink and no eyeWide: with a
    vanishing ridge the two nearly opposite keys co-activated to fit it (eyeBlink 0.4 + eyeWide 1.0)."""
    doc = arkit.load_map()
    w = dict(zip(arkit.NAMES, arkit.ArkitMapper(doc).weights(*_values({k: 0.0 for k in doc["fap_ids"]} |
                                                                          {21: -60.0, 22: -60.0}))[0]))
    for key in ("eyeBlinkLeft", "eyeWideLeft", "eyeBlinkRight", "eyeWideRight"):
        assert w[key] < 0.1, (key, w[key])


def test_blink_weight_is_lid_closure():
    """eyeBlink = 1 where the lids touch (upper + lower closure = one neutral lid gap, 1024 IRISD units), half
    of that gap reads about half, whatever way it is split between the lids; the right eye likewise."""
    doc = arkit.load_map()
    mapper = arkit.ArkitMapper(doc)
    rest = {k: 0.0 for k in doc["fap_ids"]}
    for faps, key, lo, hi in (({19: 953.0, 21: 71.0}, "eyeBlinkLeft", 0.9, 1.0),
                              ({20: 953.0, 22: 71.0}, "eyeBlinkRight", 0.9, 1.0),
                              ({19: 1080.0, 21: 200.0}, "eyeBlinkLeft", 0.95, 1.0),
                              ({19: 512.0}, "eyeBlinkLeft", 0.4, 0.6)):
        w = dict(zip(arkit.NAMES, mapper.weights(*_values(rest | faps))[0]))
        assert lo <= w[key] <= hi, (faps, key, w[key])
        assert w[arkit.mirror_names([key])[0]] < 0.1
