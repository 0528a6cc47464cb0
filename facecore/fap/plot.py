"""A picture of a FAP clip: the main FAP curves over time with low-confidence stretches shaded.

Drawn with OpenCV only (no matplotlib at run time). Panels (values in FAP units unless noted; the
y axis of each panel is symmetric around 0 when its curves go negative):

* jaw and lower lip: open_jaw (3), raise_b_midlip (5) — the mouth opens when 5 goes negative;
* lip corners: raise_l/r_cornerlip (12/13) — positive = smile, negative = frown;
* eyelids: close_t_l/r_eyelid (19/20) — 1024 = closed (a blink is a spike towards +1024);
* eyebrows: raise_l/r_i_eyebrow (31/32), raise_l/r_o_eyebrow (35/36);
* head rotation: pitch/yaw/roll (48-50) converted to degrees.

Frames whose confidence is below ``min_confidence`` (lost or untrusted; their values are
interpolated) are shaded in every panel.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facecore.fap import table
from facecore.fap.clip import FapClip
from facecore.track.trackfile import LOW_CONFIDENCE

PANELS = [
    ("jaw / lower lip", [3, 5], 1.0, ""),
    ("lip corners (+ smile, - frown)", [12, 13], 1.0, ""),
    ("upper eyelids (1024 = closed)", [19, 20], 1.0, ""),
    ("eyebrows", [31, 32, 35, 36], 1.0, ""),
    ("head rotation", list(table.HEAD_ROTATION), table.AU_RAD * 180.0 / np.pi, "deg"),
]
# BGR colours, distinguishable and print-friendly
COLOURS = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148)]
SHADE = (200, 200, 255)


def _nice_step(span: float, n: int = 4) -> float:
    raw = span / max(n, 1)
    mag = 10 ** np.floor(np.log10(raw)) if raw > 0 else 1.0
    for m in (1, 2, 2.5, 5, 10):
        if raw <= m * mag:
            return m * mag
    return 10 * mag


def render(clip: FapClip, min_confidence: float = LOW_CONFIDENCE, width: int = 1600, panel_h: int = 190,
           title: str | None = None) -> np.ndarray:
    """The plot as a BGR uint8 image (H, W, 3)."""
    import cv2

    left, right, top, gap = 90, 230, 50, 28
    H = top + len(PANELS) * (panel_h + gap) + 40
    img = np.full((H, width, 3), 255, np.uint8)
    F = clip.n_frames
    t = clip.frames / clip.fps if F else np.zeros(0)
    t0, t1 = (float(t[0]), float(t[-1])) if F > 1 else (0.0, 1.0)
    if t1 <= t0:
        t1 = t0 + 1.0
    pw = width - left - right
    font = cv2.FONT_HERSHEY_SIMPLEX

    def X(tt):
        return (left + (np.asarray(tt) - t0) / (t1 - t0) * pw).astype(np.int32)

    low = np.asarray(clip.confidence) < min_confidence
    title = title or f"{clip.name}: {F} frames, {clip.fps:g} fps, {int(low.sum())} low-confidence (shaded)"
    cv2.putText(img, title, (left, 30), font, 0.7, (0, 0, 0), 2, cv2.LINE_AA)
    # low-confidence runs
    runs = []
    i = 0
    while i < F:
        if low[i]:
            j = i
            while j + 1 < F and low[j + 1]:
                j += 1
            runs.append((i, j))
            i = j + 1
        else:
            i += 1
    half = 0.5 / clip.fps
    for p, (label, faps, scale, unit) in enumerate(PANELS):
        y0 = top + p * (panel_h + gap)
        y1 = y0 + panel_h
        for a, b in runs:
            xa = int(np.clip(X(t[a] - half), left, left + pw))
            xb = int(np.clip(X(t[b] + half), left, left + pw))
            cv2.rectangle(img, (xa, y0), (xb, y1), SHADE, -1)
        cv2.rectangle(img, (left, y0), (left + pw, y1), (0, 0, 0), 1)
        curves = []
        for k, num in enumerate(faps):
            if clip.mask[:, num - 1].any():
                curves.append((k, num, clip.fap(num) * scale))
        vals = np.concatenate([c[2][np.isfinite(c[2])] for c in curves]) if curves else np.zeros(1)
        vmax = float(np.max(np.abs(vals))) if vals.size else 1.0
        vmax = max(vmax, 1e-6 if unit else 10.0)
        lo_v = -vmax if (vals < 0).any() else 0.0
        hi_v = vmax if (vals > 0).any() or lo_v == 0 else 0.0
        if hi_v == lo_v:
            hi_v = lo_v + 1.0
        pad = 0.06 * (hi_v - lo_v)
        lo_v, hi_v = lo_v - pad, hi_v + pad

        def Y(v):
            return (y1 - (np.asarray(v) - lo_v) / (hi_v - lo_v) * panel_h).astype(np.int32)

        step = _nice_step(hi_v - lo_v)
        for tick in np.arange(np.ceil(lo_v / step) * step, hi_v, step):
            yy = int(Y(tick))
            cv2.line(img, (left, yy), (left + pw, yy), (225, 225, 225) if tick else (150, 150, 150), 1)
            txt = f"{tick:g}"
            cv2.putText(img, txt, (left - 10 - 9 * len(txt), yy + 5), font, 0.45, (60, 60, 60), 1, cv2.LINE_AA)
        for k, num, v in curves:
            ok = np.isfinite(v)
            pts = np.stack([X(t[ok]), Y(v[ok])], axis=1).reshape(-1, 1, 2)
            if len(pts) > 1:
                cv2.polylines(img, [pts], False, COLOURS[k % len(COLOURS)], 2, cv2.LINE_AA)
            name = table.info(num).name if not unit else table.info(num).name.replace("head_", "")
            ly = y0 + 22 + 22 * k
            cv2.line(img, (left + pw + 12, ly - 5), (left + pw + 36, ly - 5), COLOURS[k % len(COLOURS)], 3)
            cv2.putText(img, f"{num} {name}", (left + pw + 42, ly), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, label + (f" ({unit})" if unit else " (FAP units)"), (left + 6, y0 + 18), font, 0.5,
                    (0, 0, 0), 1, cv2.LINE_AA)
        if not curves:
            cv2.putText(img, "no data", (left + pw // 2 - 30, (y0 + y1) // 2), font, 0.6, (120, 120, 120), 1)
    # time axis
    yb = top + len(PANELS) * (panel_h + gap) - gap + 4
    step = _nice_step(t1 - t0, 10)
    for tick in np.arange(np.ceil(t0 / step) * step, t1 + 1e-9, step):
        xx = int(X(tick))
        cv2.line(img, (xx, yb - 4), (xx, yb + 2), (0, 0, 0), 1)
        txt = f"{tick:g}"
        cv2.putText(img, txt, (xx - 4 * len(txt), yb + 18), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "time (s)", (left + pw // 2 - 30, yb + 36), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def save(clip: FapClip, path: str | Path, min_confidence: float = LOW_CONFIDENCE, **kw) -> Path:
    """Render and write the plot (PNG/JPG by extension). Raises OSError if it cannot be written."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img = render(clip, min_confidence, **kw)
    try:
        ok = cv2.imwrite(str(path), img)
    except cv2.error:
        ok = False
    if not ok:
        raise OSError(f"{path}: could not write the plot (unsupported extension or unwritable path)")
    return path
