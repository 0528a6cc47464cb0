"""Retargeting logic, Blender-free: which input channel drives which avatar control.

* ``mapping``: the channel mapping model (presets ``fap`` and ``arkit``, custom JSON), validation and
  ``Mapping.evaluate(clip) -> Evaluation`` (per-target value curves).
* ``names``: matching mapped shape-key names against an avatar's keys (case, separators, L/R spellings).
* ``rotation``: quaternions and the head-frame <-> Blender axis conversion.

``blender_addon`` turns an ``Evaluation`` into Blender Actions; nothing here imports bpy.
"""
