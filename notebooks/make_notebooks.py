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
    "import os, json\nimport mi_msdi\nfrom mi_msdi.pipeline.generate import GenerateOptions, generate\n"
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
    "Loads `scenes/gaussian_human.xml`, edits a parameter through `mi.traverse`, re-renders, and "
    "differentiates an image loss with respect to the motion X through the torch bridge.",
    "import os, numpy as np, torch, mitsuba as mi\nimport mi_msdi\n"
    "root = '..' if os.path.basename(os.getcwd()) == 'notebooks' else '.'\n"
    "scene = mi.load_file(os.path.join(root, 'scenes', 'gaussian_human.xml'), spp=2, res=96, count=5000, aovs='true')  # + alpha, depth\n"
    "img = mi.render(scene)\nprint(img.shape)",
    "params = mi.traverse(scene)\nop = params['human.opacities']\nparams['human.opacities'] = op * 0.5  # a ghostly human\n"
    "params.update()\nghost = mi.render(scene)\nprint('mean alpha before/after:', float(np.array(img)[..., 3].mean()), "
    "float(np.array(ghost)[..., 3].mean()))",
    "from mi_msdi.assets.human import GaussianHuman\nfrom mi_msdi.body.motion import Motion\n"
    "from mi_msdi.render.bridge import Camera, GaussianRenderer\n"
    "human = GaussianHuman.create('procedural', count=3000)\n"
    "X = Motion.rest(1, transl=(0, human.body.floor_offset(), 0)).X.requires_grad_()\n"
    "r = GaussianRenderer({'human': human.posed_cloud(X[0].detach())}, [Camera((0, 1, 3.5), (0, 0.9, 0), width=64, height=64)])\n"
    "image = r.render(r.motion_inputs('human', human, X[0]))\nloss = image[..., :3].mean()\nloss.backward()\n"
    "print('d loss / d root translation:', X.grad[0, :3].tolist())\nassert torch.isfinite(X.grad).all()",
]

ABLATION = [
    "md:# Ablation: MSDI vs --no-msds vs --no-collision\n"
    "A straight walk half through a 1 m box, optimised three ways; every metric over the iterations.",
    "import numpy as np, torch\nimport mi_msdi\nfrom mi_msdi.assets.objects import procedural_object\n"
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
    "from PIL import Image, ImageDraw\n"
    "def plot(histories, term, w=360, h=160):\n"
    "    im = Image.new('RGB', (w, h), 'white'); d = ImageDraw.Draw(im)\n"
    "    vals = [[r.get(term, 0.0) for r in hist] for hist in histories.values()]\n"
    "    top = max(max(v) for v in vals) or 1.0\n"
    "    for c, v in zip([(40, 90, 200), (230, 140, 40), (60, 160, 80)], vals):\n"
    "        pts = [(10 + i * (w - 20) / max(1, len(v) - 1), h - 20 - (h - 40) * x / top) for i, x in enumerate(v)]\n"
    "        d.line(pts, fill=c, width=2)\n"
    "    d.text((10, 4), f'{term} (blue MSDI, orange no-msds, green no-collision)', fill='black')\n    return im\n"
    "from IPython.display import display\nfor term in ['total', 'collision', 'msds', 'traj', 'smooth']:\n    display(plot(histories, term))",
]

if __name__ == "__main__":
    for name, cells in (("quickstart", QUICKSTART), ("scene_xml", SCENE_XML), ("ablation", ABLATION)):
        nbf.write(nb(cells), os.path.join(HERE, f"{name}.ipynb"))
        print("wrote", name)
