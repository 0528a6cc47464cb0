"""groundtruth.cachekey.code_digest: the render cache key follows what the rendering code does, not its files."""

import inspect

import numpy as np

from groundtruth import render_cycles, rendered_clips
from groundtruth.cachekey import code_digest

BASE = '''
def f(x, y=2):
    """What f does."""
    from fdt import render_cycles
    import numpy as np

    z = np.hypot(x, y)  # a comment
    return render_cycles.SAMPLES * z
'''


def test_docstrings_comments_layout_and_import_paths_do_not_count():
    moved = ('def f(x, y = 2):\n    """Another docstring,\n    two lines."""\n'
             '    from groundtruth import render_cycles\n    import numpy as np\n'
             '    z = np.hypot(x, y)\n\n\n    return render_cycles.SAMPLES * z\n')
    assert code_digest(moved) == code_digest(BASE)
    indented = "\n".join("    " + line for line in BASE.splitlines())  # a method's source comes indented
    assert code_digest(indented) == code_digest(BASE)


def test_every_other_change_counts():
    changed = [BASE.replace("y=2", "y=3"), BASE.replace("np.hypot", "np.arctan2"), BASE.replace("* z", "+ z"),
               BASE.replace("    return", "    z = z + 1\n    return"), BASE.replace("def f(", "def g(")]
    digests = {code_digest(s) for s in changed}
    assert len(digests) == len(changed) and code_digest(BASE) not in digests


def test_only_a_docstring_and_imports_left():
    assert code_digest('def f():\n    """doc"""\n    import os\n') == code_digest("def f():\n    pass\n")
    assert code_digest("class A:\n    'doc'\n") == code_digest("class A:\n    pass\n")


def test_the_rendering_code_digests_the_same_wherever_it_lives():
    """The real key inputs: renaming the package in the source (what a move does to the imports and the docstrings)
    leaves their digests alone, and the two functions and the module differ from one another."""
    for code in (rendered_clips._render, rendered_clips._truth, render_cycles):
        src = inspect.getsource(code)
        assert "groundtruth" in src or code is rendered_clips._truth
        assert code_digest(src.replace("groundtruth", "elsewhere.ground_truth")) == code_digest(code)
    assert len({code_digest(rendered_clips._render), code_digest(rendered_clips._truth),
                code_digest(render_cycles)}) == 3


def test_clip_key_follows_the_recipe():
    def key(seed=1, rot=np.zeros((4, 3)), jaw=np.zeros(4), renderer="workbench", verts=np.zeros((3, 3))):
        return rendered_clips.clip_key(seed, rot, {"jawOpen": jaw}, renderer, "basis", vertices=verts)

    assert key() == key()
    others = [key(seed=2), key(rot=np.tile([0.0, 1.0, 0.0], (4, 1))), key(jaw=np.full(4, 0.5)), key(renderer="cycles"),
              key(verts=np.ones((3, 3)))]
    assert len(set(others)) == len(others) and key() not in others
