"""The package's layers: every relative import inside mi_msdi goes to a lower layer (README, Layout)."""

import ast
import os

import mi_msdi

LAYERS = [{"io", "config", "progress", "interrupts", "_llvm", "safeload"}, {"body"}, {"assets", "corpus", "prior", "planning"}, {"render"},
          {"metrics"}, {"optimise"}, {"pipeline"}, {"cli", "__init__"}]


def _imports():
    root = os.path.dirname(mi_msdi.__file__)
    for dp, _, files in os.walk(root):
        for f in files:
            if not f.endswith(".py"):
                continue
            rel = os.path.relpath(os.path.join(dp, f), root).replace(os.sep, "/")
            top = rel.split("/")[0] if "/" in rel else rel[:-3]
            for node in ast.walk(ast.parse(open(os.path.join(dp, f)).read())):
                if isinstance(node, ast.ImportFrom) and node.level > 0:
                    inside = "/" in rel
                    target = top if (node.level == 1 and inside) else (node.module or "").split(".")[0]
                    if target and target != top:
                        yield rel, top, target


def test_imports_only_go_down():
    layer = {name: i for i, names in enumerate(LAYERS) for name in names}
    up = [f"{rel} imports {target}" for rel, top, target in _imports()
          if layer.get(target, -1) >= layer.get(top, len(LAYERS))]
    assert not up, up
    assert set(layer) >= {top for _, top, _ in _imports()}  # every package has a layer
