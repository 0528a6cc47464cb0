"""68-point facial landmarks without dlib: a NumPy reader and evaluator of dlib ``shape_predictor``
models, OpenCV Haar face detection mapped to dlib's box convention, and a video mode.

Coordinates are pixels in the image frame (origin at the top-left pixel's centre, x right, y down);
boxes are dlib-style inclusive ``[left, top, right, bottom]``.
"""

from .dlib_format import ModelFormatError, ShapeModel, load_model, parse_model
from .predictor import ShapePredictor, default_model_path

__all__ = [
    "ModelFormatError",
    "ShapeModel",
    "ShapePredictor",
    "default_model_path",
    "load_model",
    "parse_model",
]
