"""Writes the notebooks from their cells (``python notebooks/make_notebooks.py``); the tests
execute the .ipynb files with nbclient."""

import os

import nbformat as nbf

HERE = os.path.dirname(os.path.abspath(__file__))


def nb(cells):
    book = nbf.v4.new_notebook()
    book.cells = [nbf.v4.new_markdown_cell(c[3:]) if c.startswith("md:") else nbf.v4.new_code_cell(c) for c in cells]
    book.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return book


QUICKSTART = [
    "md:# Quickstart: text + object -> motion -> video\n"
    "Runs `mi-msdi generate` on the embedded defaults (built-in planner, shipped prior, mannequin body, "
    "procedural Gaussian human and table) with small settings, then shows the plan, the metrics and a video.",
    "import os, json\nfrom mi_msdi.pipeline.generate import GenerateOptions, generate\n"
    "from mi_msdi.optimise.msdi import MSDIConfig\n"
    "FAST = os.environ.get('MI_MSDI_NOTEBOOK_FAST') == '1'  # the tests set this\n"
    "out = 'out/notebook_quickstart'",
    "metrics = generate(GenerateOptions('walk four meters toward a table two meters away', out=out,\n"
    "                                   msdi=MSDIConfig(iterations=8 if FAST else 100),\n"
    "                                   res=64 if FAST else 192, spp=1, count=3000 if FAST else 20000,\n"
    "                                   render_every=10 if FAST else 1, progress=False,\n"
    "                                   overwrite=True))  # rerunning the notebook replaces its own earlier run",
    "from IPython.display import Image, Video, display\ndisplay(Image(os.path.join(out, 'plan.png'), width=320))\n"
    "print(json.dumps({k: round(v, 4) for k, v in metrics.items() if isinstance(v, float)}, indent=1))",
    "display(Image(os.path.join(out, 'contact_sheet.png')))\nVideo(os.path.join(out, 'view0.mp4'), embed=True, width=256)",
]

SCENE_XML = [
    "md:# Scene XML: load, edit, re-render, differentiate\n"
    "A scene written as Mitsuba XML (the same as `scenes/gaussian_human.xml`, written here so the notebook "
    "runs from any folder): `gaussian_human` is a shape plugin, `gaussian_rf` an integrator. We render it, "
    "edit a parameter through `mi.traverse`, render again, and differentiate an image loss with respect to "
    "the motion X through the torch bridge.",
    "import os, tempfile, numpy as np, torch\nimport matplotlib.pyplot as plt\nimport mi_msdi\n"
    "mi_msdi.init()  # libLLVM found, llvm_ad_rgb selected, the plugins registered: before Mitsuba is used\n"
    "import mitsuba as mi\n"
    "from mi_msdi.render.images import linear_to_srgb\n"
    'XML = """<scene version="3.0.0">\n'
    '  <default name="count" value="5000"/>\n'
    '  <integrator type="gaussian_rf"><boolean name="aovs" value="true"/></integrator>\n'
    '  <sensor type="perspective"><float name="fov" value="35"/>\n'
    '    <transform name="to_world"><lookat origin="0, 1.3, 4.2" target="0, 0.9, 0" up="0, 1, 0"/></transform>\n'
    '    <sampler type="independent"><integer name="sample_count" value="2"/></sampler>\n'
    '    <film type="hdrfilm"><integer name="width" value="96"/><integer name="height" value="96"/></film>\n'
    "  </sensor>\n"
    '  <shape type="gaussian_human" id="human"><integer name="count" value="$count"/></shape>\n'
    '</scene>"""\n'
    "path = os.path.join(tempfile.mkdtemp(), 'gaussian_human.xml')\nopen(path, 'w').write(XML)\n"
    "scene = mi.load_file(path)\nimg = np.array(mi.render(scene))  # RGB + alpha + depth (aovs=true)\nprint(img.shape)",
    "md:Halving every Gaussian's opacity through `mi.traverse` (the scene's parameters, as for any Mitsuba "
    "scene) and rendering again: a ghost. Left to right: the render, its alpha, the ghost.",
    "params = mi.traverse(scene)\nparams['human.opacities'] = params['human.opacities'] * 0.5\nparams.update()\n"
    "ghost = np.array(mi.render(scene))\n"
    "fig, ax = plt.subplots(1, 3, figsize=(7.5, 2.8))\n"
    "for a, (im, title) in zip(ax, [(linear_to_srgb(img[..., :3]), 'render'), (img[..., 3], 'alpha'), "
    "(linear_to_srgb(ghost[..., :3]), 'opacity x 0.5')]):\n"
    "    a.imshow(np.clip(im, 0, 1), cmap='gray'); a.set_title(title); a.axis('off')\n"
    "plt.show()\nprint('mean alpha before/after:', float(img[..., 3].mean()), float(ghost[..., 3].mean()))",
    "md:The torch bridge: render the posed human from torch tensors and backpropagate an image loss to the "
    "motion X (here the root translation of one frame).",
    "from mi_msdi.assets.human import GaussianHuman\nfrom mi_msdi.body.motion import Motion\n"
    "from mi_msdi.render.bridge import GaussianRenderer\nfrom mi_msdi.render.cameras import Camera\n"
    "human = GaussianHuman.create('procedural', count=3000)\n"
    "X = Motion.rest(1, transl=(0, human.body.floor_offset(), 0)).X.requires_grad_()\n"
    "r = GaussianRenderer({'human': human.posed_cloud(X[0].detach())}, [Camera((0, 1, 3.5), (0, 0.9, 0), width=64, height=64)])\n"
    "image = r.render(r.motion_inputs('human', human, X[0]))\nloss = image[..., :3].mean()\nloss.backward()\n"
    "print('d loss / d root translation:', X.grad[0, :3].tolist())\nassert torch.isfinite(X.grad).all()",
]

ABLATION = [
    "md:# Ablation: MSDI vs --no-msds vs --no-collision\n"
    "A straight walk half through a 1 m box, optimised three ways; every metric over the iterations.",
    "import numpy as np, torch\nfrom mi_msdi.assets.objects import procedural_object\n"
    "from mi_msdi.body.models import MannequinBody\nfrom mi_msdi.body.motion import X_from_axis_angle\n"
    "from mi_msdi.optimise.msdi import MSDIConfig, MSDIOptimizer, MSDIProblem, MSDIWeights\nfrom mi_msdi.planning.plan import Plan, Waypoint\n"
    "from mi_msdi.planning.refine import Trajectory\nfrom mi_msdi.prior.prior import MotionPrior\n"
    "from mi_msdi.metrics.evaluate import motion_metrics\nfrom mi_msdi.metrics.vposer import load_vposer\nimport os\nFAST = os.environ.get('MI_MSDI_NOTEBOOK_FAST') == '1'",
    "body, prior, judge = MannequinBody(), MotionPrior.load(), load_vposer()\nN = 80  # 4 s\npose = np.zeros((N, 21, 3)); pose[:, 15, 2], pose[:, 16, 2] = -1.2, 1.2\n"
    "trans = np.stack([np.zeros(N), np.full(N, body.floor_offset()), np.linspace(0, 4, N)], 1)\n"
    "X0 = X_from_axis_angle(trans, np.zeros((N, 3)), pose.reshape(N, 63))\n"
    "pelvis = (X0[:, :3] + body.rest_joints()[0]).numpy()\n"
    "traj = Trajectory(pelvis, np.zeros(N), 20.0, Plan([Waypoint(0, 0, 0), Waypoint(4, 0, 4)], 'a person walks forward'), np.zeros(N, bool))\n"
    "box = procedural_object('box', position=(0.55, 0, 2.0), s=1.0)",
    "results, histories = {}, {}\nfor name, off in {'MSDI': [], 'no-msds': ['msds'], 'no-collision': ['collision']}.items():\n"
    "    cfg = MSDIConfig(iterations=6 if FAST else 80, lr=0.02, weights=MSDIWeights().without(*off))  # lambda_* = 0\n"
    "    X, hist = MSDIOptimizer(MSDIProblem(body, 'a person walks forward', traj, [box], prior), cfg).run(X0, progress=False)\n"
    "    results[name] = motion_metrics(X, body, traj, [box], prior, judge=judge)\n    histories[name] = hist\n"
    "keys = ['plausibility', 'prior_denoising_error', 'penetration_max_depth', 'jerk', 'foot_skating', 'trajectory_error']\n"
    "print(f\"{'variant':>14} \" + ' '.join(f'{k:>22}' for k in keys))\n"
    "for n, m in results.items():\n    print(f'{n:>14} ' + ' '.join(f'{m[k]:>22.4f}' for k in keys))",
    "md:Reading the table (80 iterations; measured 2026-12-15, the tests run 6): MSDS lowers the prior's "
    "denoising error (0.45 without it, 0.17 with it: the prior finds the motion more like its data), yet "
    "the VPoser judge scores the poses a little worse (plausibility 19.3 vs 16.9 nats per frame; lower is "
    "more plausible). The collision term takes 2 cm off the deepest penetration into the box (8.1 cm "
    "without it, 6.0 cm with it), but without MSDS the body gives way to the box most (3.4 cm): MSDS keeps "
    "pulling the pose toward the walk that goes through. The curves below show each term over the iterations.",
    "import matplotlib.pyplot as plt\n"
    "terms = ['total', 'collision', 'msds', 'traj', 'smooth']\n"
    "fig, axes = plt.subplots(1, len(terms), figsize=(15, 2.8))\n"
    "for ax, term in zip(axes, terms):\n"
    "    for name, hist in histories.items():\n"
    "        ax.plot([h.get('iteration', i) for i, h in enumerate(hist)], [h.get(term, np.nan) for h in hist], label=name)\n"
    "    ax.set_title(term); ax.set_xlabel('iteration'); ax.set_yscale('symlog', linthresh=1e-3)\n"
    "axes[0].set_ylabel('loss (weighted)'); axes[0].legend()\nplt.tight_layout(); plt.show()",
]

if __name__ == "__main__":
    for name, cells in (("quickstart", QUICKSTART), ("scene_xml", SCENE_XML), ("ablation", ABLATION)):
        nbf.write(nb(cells), os.path.join(HERE, f"{name}.ipynb"))
        print("wrote", name)
