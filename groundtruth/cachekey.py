"""Cache keys that follow what the generating code does, not where it lives.

:func:`code_digest` hashes a function's or a module's syntax tree with its docstrings and import statements removed,
written back as text (``ast.unparse``). Moving or renaming the file, editing a docstring, a comment or the layout,
or changing an import path leaves the digest alone; changing any other statement changes it. What an imported
module does is not part of a digest: a key that depends on another module's code digests that module as well
(``rendered_clips.clip_key`` does so for ``render_cycles``). ``ast.unparse`` may write a tree differently under
another Python version: there a key changes (one re-render), it never matches a clip made by other code.
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import textwrap

_DOCUMENTED = (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)


class _Strip(ast.NodeTransformer):
    def generic_visit(self, node):
        super().generic_visit(node)
        for name, value in ast.iter_fields(node):
            if not (isinstance(value, list) and value and isinstance(value[0], ast.stmt)):
                continue
            body = [s for s in value if not isinstance(s, (ast.Import, ast.ImportFrom))]
            if (name == "body" and isinstance(node, _DOCUMENTED) and body and isinstance(body[0], ast.Expr)
                    and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
                body = body[1:]
            setattr(node, name, body or ([ast.Pass()] if name == "body" else []))
        return node


def code_digest(code) -> bytes:
    """sha256 of ``code`` (a function, a class, a module or source text) without docstrings and imports."""
    src = code if isinstance(code, str) else inspect.getsource(code)
    tree = _Strip().visit(ast.parse(textwrap.dedent(src)))
    return hashlib.sha256(ast.unparse(tree).encode()).digest()
