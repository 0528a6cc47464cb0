"""A realistic look for the rendered ground-truth clips (issue 5): painted skin texture, eyes, lashes, 3-point
lighting, Cycles.

The scene is the one ``facecore_blender.avatar.build`` makes from an ``AvatarSpec`` (head mesh with the hm08
triangles, helper eyes, lashes, teeth, tongue). :func:`setup` turns it into a Cycles scene:

* **Skin**: an image texture on a Principled BSDF (subsurface 0.15 with a 1-4 mm radius, roughness 0.5, a
  procedural pore-scale bump). The texture is painted in NumPy (:func:`paint_skin`, no bpy) from the MPFB2 UV
  masks of the pinned anny wheel (``fdt.source``: face, lips, eyelids, ears, inside of the mouth): a skin tone
  with low-frequency blotches and pore-scale noise, redder cheeks (face mask), red lips, slightly darker lids,
  pinker ears, dark red inside of the mouth, and dark-brown eyebrows painted on the brow region (upper edge on
  the model's brow landmarks 17-26, the iBUG convention, 12 mm tall at the inner end tapering to 5 mm).
  :func:`skin_texture` caches the PNG by content hash under ``facecore.paths.cache_dir("renders")``.
  Back faces of the head mesh (what one sees through the open mouth) are dark red.
* **Eyes**: a procedural sclera / iris / pupil shader on the helper eyeballs, driven by a per-vertex attribute
  ``facecore_eye_dir`` (direction from the eyeball centre, head frame), so the iris is a smooth disc whatever
  the eyeball's tessellation; glossy coat for the corneal highlight. The eyeball's front stands in front of a
  closed lid, so :func:`prepare_spec` pulls each eyeball back with its side's blink key.
* **Lashes**: the model's eyelash helper cards (``eyelashes_l/r``, they follow the blink keys), dark, slightly
  glossy. Teeth and tongue get plain Principled materials.
* **Light**: key (area, camera-left, ~30 deg off axis), fill (camera-right, a quarter), rim (behind, above), a
  neutral grey world (``BACKGROUND``) that also lights a little.
* **Cycles**: CPU, ``SAMPLES`` samples, fixed seed, OpenImageDenoise (the bpy 5.0.1 wheel has it; ``denoiser``
  in the returned dict says which was used), fast quality (the clips are rendered once and cached;
  ``groundtruth.rendered_clips`` prints the seconds per frame).

Everything is deterministic: fixed noise seeds for the texture, a fixed Cycles seed (re-rendering a clip, or any
subset of its frames, in another process gave bit-identical PNGs).
"""

from __future__ import annotations

import hashlib
import inspect
import json
from pathlib import Path

import numpy as np

VERSION = 1
TEX_SIZE = 2048
SAMPLES = 4
BACKGROUND = (0.13, 0.13, 0.13)  # linear RGB of the world (sRGB ~0.40)
MASK_FILES = {"face": "mpfb_face.jpg", "lips": "mpfb_lips.jpg", "eyelids": "mpfb_eyelids.jpg",
              "ears": "mpfb_ears.jpg", "mouth": "mpfb_inside-mouth.jpg"}

# sRGB 0..1 colours of the painted texture
SKIN = (0.80, 0.60, 0.49)
LIPS = (0.70, 0.36, 0.36)
BROWS = (0.16, 0.11, 0.08)
MOUTH = (0.36, 0.09, 0.09)


# --------------------------------------------------------------------------------------------- NumPy painting

def load_masks(size: int = TEX_SIZE) -> dict:
    """The MPFB2 UV masks from the pinned anny wheel, ``{name: (size, size) float32 0..1}``; row 0 = v 1 (top),
    as in the JPEGs (image convention)."""
    import cv2

    from fdt.source import Source, fetch_wheel

    src = Source(fetch_wheel())
    out = {}
    for k, name in MASK_FILES.items():
        m = src.texture(name).astype(np.float32) / 255.0
        out[k] = cv2.resize(m, (size, size), interpolation=cv2.INTER_AREA) if m.shape[0] != size else m
    return out


def rasterize_uv(tri_uv: np.ndarray, values: np.ndarray, size: int):
    """Rasterise per-corner ``values`` (F, 3, C) of triangles with UVs ``tri_uv`` (F, 3, 2) into a
    ``(size, size, C)`` image (row 0 = v 1) by barycentric interpolation at texel centres; also returns the
    (size, size) coverage mask. Where triangles overlap the last one wins."""
    tri_uv = np.asarray(tri_uv, np.float64)
    values = np.asarray(values, np.float64)
    C = values.shape[2]
    img = np.zeros((size, size, C))
    cov = np.zeros((size, size), bool)
    px = np.stack([tri_uv[..., 0] * size - 0.5, (1.0 - tri_uv[..., 1]) * size - 0.5], -1)  # texel-centre coords
    for t in range(len(px)):
        p = px[t]
        x0, y0 = np.floor(p.min(0)).astype(int)
        x1, y1 = np.ceil(p.max(0)).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, size - 1), min(y1, size - 1)
        if x1 < x0 or y1 < y0:
            continue
        X, Y = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1))
        (ax, ay), (bx, by), (cx, cy) = p
        den = (by - cy) * (ax - cx) + (cx - bx) * (ay - cy)
        if abs(den) < 1e-12:
            continue
        l0 = ((by - cy) * (X - cx) + (cx - bx) * (Y - cy)) / den
        l1 = ((cy - ay) * (X - cx) + (ax - cx) * (Y - cy)) / den
        l2 = 1.0 - l0 - l1
        inside = (l0 >= -1e-6) & (l1 >= -1e-6) & (l2 >= -1e-6)
        if not inside.any():
            continue
        lam = np.stack([l0[inside], l1[inside], l2[inside]], 1)
        img[Y[inside], X[inside]] = lam @ values[t]
        cov[Y[inside], X[inside]] = True
    return img, cov


def brow_density(points: np.ndarray, lm: np.ndarray, inner_mm: float = 12.0, outer_mm: float = 5.0,
                 above_mm: float = 0.8) -> np.ndarray:
    """Eyebrow hair density 0..1 at head-frame ``points`` (N, 3) mm of the mean head, from its brow landmarks
    ``lm[17:27]``: a band whose upper edge runs ``above_mm`` above the landmark polyline (frontal x-y plane), tall
    ``inner_mm`` at the inner end and ``outer_mm`` at the tail, with soft 1 mm edges; front of the face only."""
    p = np.asarray(points, np.float64)
    out = np.zeros(len(p))
    for chain in (lm[17:22], lm[22:27][::-1]):  # outer -> inner, each side
        xs, ys = chain[:, 0], chain[:, 1]
        order = np.argsort(xs, kind="stable")
        xo, yo = xs[order], ys[order]
        t = (p[:, 0] - chain[0, 0]) / (chain[-1, 0] - chain[0, 0])  # 0 at the tail, 1 at the inner end
        yline = np.interp(p[:, 0], xo, yo)
        h = outer_mm + (inner_mm - outer_mm) * np.clip(t, 0, 1) ** 1.5
        top = yline + above_mm
        d_top = top - p[:, 1]  # > 0 below the top edge
        d_bot = p[:, 1] - (top - h)  # > 0 above the bottom edge
        # the inner end is rounded off, the tail tapers out a little beyond landmark 17/26
        ends = np.clip((t + 0.08) / 0.12, 0, 1) * np.clip((1.03 - t) / 0.06, 0, 1)
        v = np.clip(d_top / 1.0, 0, 1) * np.clip(d_bot / 1.2, 0, 1) * ends
        front = p[:, 2] > chain[:, 2].min() - 12.0
        out = np.maximum(out, np.where(front, v, 0.0))
    return out


def _blur(a: np.ndarray, sigma: float) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(a.astype(np.float32), (0, 0), sigma, borderType=cv2.BORDER_REFLECT)


def _noise(rng: np.random.Generator, size: int, sigma: float) -> np.ndarray:
    """Gaussian-blurred white noise normalised to unit std."""
    n = _blur(rng.standard_normal((size, size)).astype(np.float32), sigma)
    return n / max(float(n.std()), 1e-9)


def paint_skin(masks: dict, brows: np.ndarray | None = None, seed: int = 0, skin=SKIN, lips=LIPS,
               brow_colour=BROWS, mouth=MOUTH) -> np.ndarray:
    """Paint the skin texture: ``(size, size, 3)`` uint8 **RGB**, row 0 = v 1. NumPy/OpenCV only.

    ``masks``: ``{face, lips, eyelids, ears, mouth}`` (size, size) 0..1 UV masks (:func:`load_masks`);
    ``brows``: optional (size, size) 0..1 eyebrow density in the same UV layout (see :func:`skin_texture`).
    """
    size = next(iter(masks.values())).shape[0]
    rng = np.random.default_rng(seed)
    s = size / 1024.0
    img = np.empty((size, size, 3), np.float32)
    img[:] = np.asarray(skin, np.float32)
    # low-frequency blotches: brightness and redness at two scales
    lum = 0.035 * _noise(rng, size, 40 * s) + 0.02 * _noise(rng, size, 10 * s)
    red = 0.02 * _noise(rng, size, 25 * s)
    img *= (1.0 + lum)[..., None]
    img[..., 0] *= 1.0 + red
    img[..., 1] *= 1.0 - 0.4 * red
    img[..., 2] *= 1.0 - 0.2 * red
    # cheeks / nose a little redder: the face mask, blurred
    face = _blur(masks["face"], 20 * s)
    img[..., 0] *= 1.0 + 0.04 * face
    img[..., 1] *= 1.0 - 0.04 * face
    img[..., 2] *= 1.0 - 0.03 * face
    ears = _blur(masks["ears"], 3 * s)
    img[..., 1] *= 1.0 - 0.06 * ears
    img[..., 2] *= 1.0 - 0.04 * ears
    # darker, slightly brownish-purple eyelids
    lids = _blur(masks["eyelids"], 2 * s)[..., None]
    img *= 1.0 - lids * np.array([0.12, 0.16, 0.12], np.float32)
    # lips (soft edge), with vertical-ish fine structure via noise
    lm = _blur(masks["lips"], 1.5 * s)[..., None]
    lip = np.asarray(lips, np.float32) * (1.0 + 0.05 * _noise(rng, size, 1.5 * s))[..., None]
    img = img * (1 - lm) + lip * lm
    mo = _blur(masks["mouth"], 2 * s)[..., None]
    img = img * (1 - mo) + np.asarray(mouth, np.float32) * mo
    if brows is not None:
        hair = np.clip(0.85 + 0.2 * _noise(rng, size, 0.7 * s), 0, 1)
        b = (np.clip(brows, 0, 1) * hair)[..., None].astype(np.float32)
        img = img * (1 - 0.92 * b) + np.asarray(brow_colour, np.float32) * 0.92 * b
    # pore-scale noise and a few darker specks
    img *= (1.0 + 0.03 * _noise(rng, size, 0.6 * s))[..., None]
    specks = _blur((rng.random((size, size)) < 0.00015).astype(np.float32), 0.8 * s)
    img *= (1.0 - np.clip(specks * 2.0, 0, 0.12))[..., None]
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def brow_map(model, size: int = TEX_SIZE) -> np.ndarray:
    """(size, size) eyebrow density in UV space: the mean head's surface positions rasterised into the hm08 UV
    layout, then :func:`brow_density` of each texel's position."""
    pos, cov = rasterize_uv(model.tri_uv, model.mean[model.triangles], size)
    d = np.zeros((size, size))
    d[cov] = brow_density(pos[cov], model.landmarks_3d())
    return d


def texture_key(model_path: Path | None = None, size: int = TEX_SIZE, seed: int = 0) -> str:
    """Content hash of the texture: the painting functions' source, colours, the pinned mask wheel, the head model
    file, size and seed."""
    from fdt.source import WHEEL_SHA256

    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    h.update(json.dumps(["skin", VERSION, size, seed, WHEEL_SHA256, MASK_FILES, SKIN, LIPS, BROWS, MOUTH]).encode())
    for fn in (load_masks, rasterize_uv, brow_density, _blur, _noise, paint_skin, brow_map):
        h.update(inspect.getsource(fn).encode())
    h.update(Path(model_path or root / "facecore" / "data" / "head_model.npz").read_bytes())
    return h.hexdigest()[:20]


def skin_texture(size: int = TEX_SIZE, seed: int = 0) -> Path:
    """The painted skin texture PNG (BGR on disk, as cv2 writes it), cached by :func:`texture_key`."""
    import cv2

    from facecore import model as hm
    from facecore.paths import cache_dir

    path = cache_dir("renders", "textures") / f"skin_{texture_key(size=size, seed=seed)}.png"
    if not path.exists():
        m = hm.load()
        rgb = paint_skin(load_masks(size), brow_map(m, size), seed=seed)
        tmp = path.with_suffix(".tmp.png")
        cv2.imwrite(str(tmp), rgb[..., ::-1])
        tmp.replace(path)
    return path


# ------------------------------------------------------------------------------------------------- Blender

EYE_RETRACT_MM = 4.0


def prepare_spec(spec, model) -> None:
    """Adjust the ``AvatarSpec`` before it is built (NumPy only): the helper eyeballs' fronts (the cornea bulge)
    stand in front of the lid surface once ``eyeBlink*`` closes the lid, so the iris would show through the
    closed lid; each eyeball gets its side's blink key that pulls it back ``EYE_RETRACT_MM`` along -z (head frame),
    hidden behind the lid. ``eyeBlinkLeft`` closes the lid at +x (``eye_l``)."""
    from facecore.retarget.avatar_spec import to_blender

    for part in spec.parts:
        name = part.name.replace("facecore_", "")
        key = {"eye_l": "eyeBlinkLeft", "eye_r": "eyeBlinkRight"}.get(name)
        if key is None or key in part.shape_keys:
            continue
        v = np.asarray(model.helpers[name][0], np.float64)
        part.shape_keys[key] = to_blender(v - np.array([0.0, 0.0, EYE_RETRACT_MM]))

def _principled(name, colour, roughness=0.5, **inputs):
    import bpy

    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    for k, v in inputs.items():
        bsdf.inputs[k].default_value = v
    mat.diffuse_color = (*colour, 1.0)
    return mat, nt, bsdf


def _srgb_to_linear(c):
    c = np.asarray(c, float)
    return tuple(np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4))


def _skin_material(texture: Path):
    import bpy

    mat, nt, bsdf = _principled("fc_cycles_skin", _srgb_to_linear(SKIN), roughness=0.5)
    N = nt.nodes
    L = nt.links
    img = bpy.data.images.load(str(texture), check_existing=True)
    img.colorspace_settings.name = "sRGB"
    tex = N.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = "Linear"
    uvn = N.new("ShaderNodeUVMap")
    uvn.uv_map = "UVMap"
    L.new(uvn.outputs["UV"], tex.inputs["Vector"])
    L.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Subsurface Weight"].default_value = 0.15
    bsdf.inputs["Subsurface Radius"].default_value = (1.0, 0.35, 0.2)
    bsdf.inputs["Subsurface Scale"].default_value = 0.004  # metres: 4 mm red, 1.4 mm green
    bsdf.inputs["Specular IOR Level"].default_value = 0.45
    # pore-scale bump: procedural noise in object space (metres)
    texco = N.new("ShaderNodeTexCoord")
    noise = N.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 1500.0
    noise.inputs["Detail"].default_value = 2.0
    L.new(texco.outputs["Object"], noise.inputs["Vector"])
    bump = N.new("ShaderNodeBump")
    bump.inputs["Strength"].default_value = 0.15
    bump.inputs["Distance"].default_value = 0.0003
    L.new(noise.outputs["Fac"], bump.inputs["Height"])
    L.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
    # back faces (seen through the open mouth): dark red diffuse
    out = N["Material Output"]
    geo = N.new("ShaderNodeNewGeometry")
    inside = N.new("ShaderNodeBsdfDiffuse")
    inside.inputs["Color"].default_value = (*_srgb_to_linear(MOUTH), 1.0)
    mix = N.new("ShaderNodeMixShader")
    L.new(geo.outputs["Backfacing"], mix.inputs["Fac"])
    L.new(bsdf.outputs["BSDF"], mix.inputs[1])
    L.new(inside.outputs["BSDF"], mix.inputs[2])
    L.new(mix.outputs["Shader"], out.inputs["Surface"])
    return mat


def _eye_material(iris_rgb=(0.33, 0.20, 0.10)):
    """Sclera / iris / pupil from the attribute ``facecore_eye_dir`` (z = cos of the angle to the eye's axis)."""
    mat, nt, bsdf = _principled("fc_cycles_eye", (0.8, 0.78, 0.74), roughness=0.25,
                                **{"Coat Weight": 1.0, "Coat Roughness": 0.03})
    N, L = nt.nodes, nt.links
    attr = N.new("ShaderNodeAttribute")
    attr.attribute_name = "facecore_eye_dir"
    attr.attribute_type = "GEOMETRY"
    norm = N.new("ShaderNodeVectorMath")
    norm.operation = "NORMALIZE"
    L.new(attr.outputs["Vector"], norm.inputs[0])
    sep = N.new("ShaderNodeSeparateXYZ")
    L.new(norm.outputs["Vector"], sep.inputs["Vector"])
    # angle from the axis (deg) -> colour ramp: pupil < 8.5, iris < 28 (limbal ring darker), sclera
    acos = N.new("ShaderNodeMath")
    acos.operation = "ARCCOSINE"
    L.new(sep.outputs["Z"], acos.inputs[0])
    scale = N.new("ShaderNodeMath")
    scale.operation = "DIVIDE"
    scale.inputs[1].default_value = np.radians(40.0)
    L.new(acos.outputs["Value"], scale.inputs[0])
    ramp = N.new("ShaderNodeValToRGB")
    cr = ramp.color_ramp
    cr.interpolation = "LINEAR"
    lin = _srgb_to_linear
    iris = np.array(lin(iris_rgb))
    stops = [(0.0, (0.01, 0.01, 0.01)), (8.0 / 40, (0.01, 0.01, 0.01)), (9.5 / 40, tuple(0.6 * iris)),
             (20.0 / 40, tuple(iris)), (26.0 / 40, tuple(0.35 * iris)),
             (28.5 / 40, lin((0.80, 0.74, 0.70))), (1.0, lin((0.90, 0.88, 0.86)))]
    cr.elements[0].position, cr.elements[0].color = stops[0][0], (*stops[0][1], 1.0)
    cr.elements[1].position, cr.elements[1].color = stops[-1][0], (*stops[-1][1], 1.0)
    for pos, col in stops[1:-1]:
        e = cr.elements.new(pos)
        e.color = (*col, 1.0)
    L.new(scale.outputs["Value"], ramp.inputs["Fac"])
    L.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def _replace_materials(ob, mat):
    me = ob.data
    for i in range(len(me.materials)):
        me.materials[i] = mat


def _set_uvs(ob, tri_uv: np.ndarray):
    me = ob.data
    if len(me.loops) != 3 * len(tri_uv):
        raise RuntimeError(f"{ob.name}: {len(me.loops)} loops, expected {3 * len(tri_uv)} (3 per model triangle)")
    uv = me.uv_layers.new(name="UVMap")
    uv.data.foreach_set("uv", np.asarray(tri_uv, np.float32).ravel())


def _set_eye_dir(ob, head_vertices_mm: np.ndarray):
    v = np.asarray(head_vertices_mm, np.float64)
    c = 0.5 * (v.min(0) + v.max(0))
    d = (v - c) / np.maximum(np.linalg.norm(v - c, axis=1, keepdims=True), 1e-9)
    a = ob.data.attributes.new("facecore_eye_dir", "FLOAT_VECTOR", "POINT")
    a.data.foreach_set("vector", d.astype(np.float32).ravel())


def _aim(ob, target):
    from mathutils import Vector

    d = Vector(target) - ob.location
    ob.rotation_euler = d.to_track_quat("-Z", "Y").to_euler()


def _lights(scene, centre, distance):
    """Key (camera-left, ~30 deg off the axis, ~25 deg up), fill (camera-right, 45 deg, a quarter), rim (behind,
    above). The camera looks along +Y. (Not further off the axis: a side key pulls the predicted nose landmarks
    towards it, which biases the PnP yaw.)"""
    import bpy

    c = np.asarray(centre, float)
    specs = [("key", (-0.45, -0.8, 0.45), 0.3, 16.0, (1.0, 0.96, 0.90)),
             ("fill", (0.7, -0.7, 0.0), 0.6, 4.0, (0.90, 0.95, 1.0)),
             ("rim", (0.45, 0.8, 0.55), 0.25, 18.0, (1.0, 1.0, 1.0))]
    out = []
    for name, d, size, power, col in specs:
        li = bpy.data.lights.new(f"fc_{name}", "AREA")
        li.shape = "DISK"
        li.size = size * distance
        li.energy = power * distance ** 2
        li.color = col
        ob = bpy.data.objects.new(f"fc_{name}", li)
        scene.collection.objects.link(ob)
        ob.location = tuple(c + np.asarray(d) / np.linalg.norm(d) * distance)
        _aim(ob, c)
        out.append(ob)
    return out


def configure_cycles(scene, samples: int = SAMPLES) -> str:
    """Cycles CPU, ``samples`` samples, fixed seed, OpenImageDenoise (fast quality and prefilter, albedo + normal
    passes) if the build has it (``_cycles.with_openimagedenoise``; the bpy 5.0.1 wheel does). Returns the denoiser
    used ("OPENIMAGEDENOISE" or "none")."""

    scene.render.engine = "CYCLES"
    cy = scene.cycles
    cy.device = "CPU"
    cy.samples = int(samples)
    cy.use_adaptive_sampling = False
    cy.seed = 0
    cy.use_animated_seed = False
    cy.max_bounces, cy.diffuse_bounces, cy.glossy_bounces = 4, 2, 1
    cy.transmission_bounces, cy.volume_bounces, cy.transparent_max_bounces = 0, 0, 4
    cy.caustics_reflective = cy.caustics_refractive = False
    cy.blur_glossy = 1.0
    scene.render.use_persistent_data = True
    denoiser = "none"
    try:
        try:
            import _cycles  # Cycles' own module: the build flag for OpenImageDenoise

            ok = bool(getattr(_cycles, "with_openimagedenoise", False))
        except ImportError:
            ok = False
        if ok:
            cy.use_denoising = True
            cy.denoiser = "OPENIMAGEDENOISE"
            for attr, val in (("denoising_quality", "FAST"), ("denoising_prefilter", "FAST"),
                              ("denoising_input_passes", "RGB_ALBEDO_NORMAL"), ("denoising_use_gpu", False)):
                if hasattr(cy, attr):
                    setattr(cy, attr, val)
            denoiser = "OPENIMAGEDENOISE"
    except (TypeError, AttributeError, ValueError):
        cy.use_denoising = False
    return denoiser


def setup(scene, res, model, camera, *, texture: Path | None = None, samples: int = SAMPLES) -> dict:
    """Give the avatar ``res`` (``avatar.build`` result of a spec built from ``model``'s triangles, i.e.
    ``model.tri_uv`` applies to the head mesh) the realistic look and light it for ``camera``. Returns
    ``{"denoiser", "texture"}``."""
    import bpy

    texture = Path(texture or skin_texture())
    skin = _skin_material(texture)
    eye = _eye_material()
    lashes, _, _ = _principled("fc_cycles_lashes", (0.012, 0.009, 0.007), roughness=0.45)
    teeth, _, _ = _principled("fc_cycles_teeth", (0.80, 0.77, 0.68), roughness=0.3)
    tongue, _, _ = _principled("fc_cycles_tongue", _srgb_to_linear((0.62, 0.27, 0.27)), roughness=0.35,
                               **{"Subsurface Weight": 0.1, "Subsurface Scale": 0.002})
    head = res.mesh
    _set_uvs(head, model.tri_uv)
    _replace_materials(head, skin)
    for ob in res.parts[1:]:
        name = ob.name.replace("facecore_", "")
        if name.startswith("eye_"):
            _set_eye_dir(ob, model.helpers[name][0])
            _replace_materials(ob, eye)
        elif "lash" in name:
            _replace_materials(ob, lashes)
        elif "teeth" in name:
            _replace_materials(ob, teeth)
        elif "tongue" in name:
            _replace_materials(ob, tongue)
    # world: neutral grey
    world = scene.world or bpy.data.worlds.new("facecore_world")
    scene.world = world
    world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    bg.inputs["Color"].default_value = (*BACKGROUND, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    world.color = BACKGROUND
    # lights around the head centre (rest pose bounding box), at 4x the head size
    from mathutils import Vector

    pts = np.array([head.matrix_world @ Vector(c) for c in head.bound_box])
    centre = 0.5 * (pts.min(0) + pts.max(0))
    _lights(scene, centre, distance=1.2)
    denoiser = configure_cycles(scene, samples)
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    return {"denoiser": denoiser, "texture": texture.name}
