"""The package's layers: every import inside mi_msdi, relative or absolute, goes to a lower layer
(docs/architecture.md, Layers)."""

import ast
import os

import mi_msdi

LAYERS = [
    {"_llvm", "errors"},
    {"io", "config", "progress", "interrupts", "_mitsuba", "safeload"},
    {"body"},
    {"assets", "corpus", "prior", "planning"},
    {"render"},
    {"plugins"},
    {"metrics"},
    {"optimise"},
    {"stages"},
    {"pipeline"},
    {"cli", "__init__"},
]
ROOT = os.path.dirname(mi_msdi.__file__)


def _targets(node: ast.AST, rel: str, top: str):
    """The top-level parts of mi_msdi that one import statement in file ``rel`` reaches."""
    if isinstance(node, ast.ImportFrom) and node.level > 0:
        inside = "/" in rel
        if node.level == 1 and inside:  # a sibling module of the same package
            yield top
        elif node.module:
            yield node.module.split(".")[0]
        else:  # from .. import x
            yield from (a.name for a in node.names)
    elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "mi_msdi":
        parts = node.module.split(".")
        if len(parts) > 1:
            yield parts[1]
        else:  # from mi_msdi import x: a module or package of it, else the package's own namespace
            for a in node.names:
                yield (
                    a.name
                    if os.path.exists(os.path.join(ROOT, a.name)) or os.path.exists(os.path.join(ROOT, a.name + ".py"))
                    else "__init__"
                )
    elif isinstance(node, ast.Import):
        for a in node.names:
            parts = a.name.split(".")
            if parts[0] == "mi_msdi" and len(parts) > 1:  # a bare `import mi_msdi` only initialises it
                yield parts[1]


def _imports():
    for dp, _, files in os.walk(ROOT):
        for f in files:
            if not f.endswith(".py"):
                continue
            rel = os.path.relpath(os.path.join(dp, f), ROOT).replace(os.sep, "/")
            top = rel.split("/")[0] if "/" in rel else rel[:-3]
            for node in ast.walk(ast.parse(open(os.path.join(dp, f)).read())):
                for target in _targets(node, rel, top):
                    if target != top:
                        yield rel, top, target


def test_imports_only_go_down():
    layer = {name: i for i, names in enumerate(LAYERS) for name in names}
    found = list(_imports())
    assert any(rel.startswith("plugins/") for rel, _, _ in found)  # absolute imports are read too
    up = [
        f"{rel} imports {target}" for rel, top, target in found if layer.get(target, -1) >= layer.get(top, len(LAYERS))
    ]
    assert not up, up
    assert set(layer) >= {top for _, top, _ in found} | {t for _, _, t in found}  # every part has a layer


def test_every_form_of_import_is_read():
    """Each spelling of an import names the part it reaches (so an upward one cannot hide)."""

    def targets(src, rel="body/x.py", top="body"):
        return [t for node in ast.walk(ast.parse(src)) for t in _targets(node, rel, top)]

    assert targets("from ..pipeline.generate import generate") == ["pipeline"]
    assert targets("from mi_msdi.pipeline.generate import generate") == ["pipeline"]
    assert targets("import mi_msdi.render.bridge") == ["render"]
    assert targets("from mi_msdi import plugins, set_variant") == ["plugins", "__init__"]
    assert targets("from .. import stages") == ["stages"]
    assert targets("from . import motion") == ["body"]
    assert targets("import mi_msdi") == [] and targets("import torch") == []


def test_everything_below_rendering_imports_without_drjit_or_mitsuba():
    """Bodies, planning, the prior, the optimiser, the metrics and the motion stages load neither
    Dr.Jit nor Mitsuba (so they import and run without libLLVM); rendering sets them up on first use."""
    import subprocess
    import sys

    mods = [
        "mi_msdi",
        "mi_msdi.body.models",
        "mi_msdi.body.features",
        "mi_msdi.planning.builtin",
        "mi_msdi.planning.llm",
        "mi_msdi.planning.refine",
        "mi_msdi.prior.prior",
        "mi_msdi.prior.load",
        "mi_msdi.optimise.msdi",
        "mi_msdi.metrics.evaluate",
        "mi_msdi.stages.job",
        "mi_msdi.corpus.build",
        "mi_msdi.render.cameras",
    ]
    code = (
        "import sys\n"
        + "".join(f"import {m}\n" for m in mods)
        + "print(sorted(m for m in ('drjit', 'mitsuba') if m in sys.modules))\n"
        "import mi_msdi.render.bridge\n"  # and rendering does set them up, plugins included
        "import mitsuba as mi\n"
        "print(mi.variant(), 'GaussianRF' in str(mi.load_dict({'type': 'gaussian_rf'})))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    first, second = out.stdout.strip().splitlines()[-2:]
    assert first == "[]", first
    assert second.split()[0].endswith("_ad_rgb") and second.split()[1] == "True", second
