"""Argument and input errors of ``facecore avatar/retarget/batch``: clear messages naming the file,
exit status 2, raised before Blender is involved."""

from __future__ import annotations

import pytest

from facecore.cli import main as cli


@pytest.mark.parametrize("argv, match", [
    (["retarget", "clip.xyz", "--avatar", "a.blend", "--out", "o.blend"], "clip.xyz: unknown input type"),
    (["retarget", "clip.fap", "--avatar", "a.blend", "--out", "o.txt"], "o.txt: --out must be a .blend"),
    (["retarget", "clip.fap", "--avatar", "a.blend", "--out", "o.blend", "--export", "o.obj"], "o.obj: --export"),
    (["retarget", "clip.fap", "--avatar", "a.blend", "--out", "o.blend", "--smoothing", "2"], "--smoothing"),
    (["retarget", "clip.fap", "--avatar", "a.blend", "--out", "o.blend", "--gain", "-1"], "--gain"),
    (["avatar", "--out", "avatar.fbx"], "avatar.fbx: the avatar must be a .blend"),
    (["batch", "a.fap", "--avatar", "missing.blend", "--out", "d"], "missing.blend: no such avatar file"),
    (["batch", "a.fap", "--avatar", "x.blend", "--out", "d", "--jobs", "0"], "--jobs must be >= 1"),
])
def test_user_errors(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "x.blend").write_bytes(b"")
    assert cli(argv) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err


def test_missing_clip_file_is_named(tmp_path, capsys, monkeypatch):
    pytest.importorskip("bpy")
    monkeypatch.chdir(tmp_path)
    assert cli(["retarget", "nope.fap", "--avatar", "a.blend", "--out", "o.blend"]) == 2
    assert "nope.fap: no such file" in capsys.readouterr().err
