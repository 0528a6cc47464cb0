"""68-point facial landmarks without dlib: a NumPy reader and evaluator of dlib ``shape_predictor``
models, OpenCV Haar face detection mapped to dlib's box convention, and a video mode.

Coordinates are pixels in the image frame (origin at the top-left pixel's centre, x right, y down);
boxes are dlib-style inclusive ``[left, top, right, bottom]``. Images are uint8, (H, W) grey or
(H, W, 3) colour (BGR or RGB: the predictor uses the channel mean, as dlib does for RGB).

>>> from facecore.landmarks import ShapePredictor, FaceDetector
>>> sp = ShapePredictor.load()                 # explicit path, else face_recognition_models,
...                                            # else /usr/share/dlib; parsed once, then cached
>>> det = FaceDetector().detect_one(image)     # Detection(box, score, cascade, haar) or None
>>> pts = sp.predict(image, det.box)           # (68, 2) int64, identical to dlib's output
>>> sub = sp.predict(image, det.box, mode="subpixel")   # (68, 2) float64, same cascade unrounded
>>> nxt = sp.predict_from_shape(next_image, sub)        # start from a given shape (tracking)

Modules: :mod:`.dlib_format` (file format, validation, cache, writer), :mod:`.predictor`,
:mod:`.detect` (Haar cascades, box mapping, choosing a face), :mod:`.video` (VideoLandmarker),
:mod:`.metrics` (NME with outer-eye-corner normalisation).

The default 68-point model was trained on iBUG 300-W data whose licence excludes commercial use;
point ``ShapePredictor.load(path)`` (or ``$FACECORE_SHAPE_PREDICTOR``) at your own model file.
"""

from .detect import Detection, FaceDetector, choose_face
from .dlib_format import ModelFormatError, ShapeModel, load_model, parse_model
from .predictor import ShapePredictor, default_model_path

__all__ = [
    "Detection",
    "FaceDetector",
    "ModelFormatError",
    "ShapeModel",
    "ShapePredictor",
    "choose_face",
    "default_model_path",
    "load_model",
    "parse_model",
]
