"""Package list for setuptools (everything else is in pyproject.toml).

``blender_addon/`` (the Blender glue, which imports bpy) is installed as the package
``facecore_blender`` so the headless commands (``facecore avatar/retarget/batch``) can run it through
the ``bpy`` module. ``import facecore`` never imports it.
"""

from setuptools import find_namespace_packages, find_packages, setup

addon = ["facecore_blender" + p[len("blender_addon"):] for p in find_packages(include=["blender_addon*"])]
setup(
    # namespace packages too, so the data folders (facecore/data, facecore/fap/data, ...) are listed
    packages=find_namespace_packages(include=["facecore", "facecore.*"], exclude=["*.__pycache__"]) + ["facecore_blender"] + addon[1:],
    package_dir={"facecore_blender": "blender_addon"},
)
