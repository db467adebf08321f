"""One vocabulary for ``generate``'s settings, whichever door they come through.

A command-line flag, a YAML key and a JSONL key name a setting by the same dotted path
(``--msdi.iterations 50``, ``msdi: {iterations: 50}``, ``{"msdi.iterations": 50}``). The presets
(:data:`PRESETS`: ``seed``, ``off``) are shorthands that stand for dotted keys; :func:`merge`
expands them, checks every value against its field (type and bounds) and applies them to a base
(the defaults of an instruction, or a run's ``config.yaml``): the one function behind
``mi-msdi generate``, ``--config`` files and ``mi-msdi batch`` files.

>>> from mi_msdi.pipeline.generate import GenerateOptions
>>> o = merge(GenerateOptions("walk to the box"), {"seed": 3, "off": ["collision"]})
>>> (o.seed, o.msdi.seed, o.msdi.weights.lambda_collision)
(3, 3, 0.0)
"""

from __future__ import annotations

from typing import Callable

from ..config import ConfigError, from_plain, with_changes

RUNTIME = ("out", "resume", "overwrite", "progress")  # how a run is carried out, not what it computes


def _seed(value, given: dict) -> dict:
    return {"seed": value, **({} if "msdi.seed" in given else {"msdi.seed": value})}


def _off(terms, given: dict) -> dict:
    from ..optimise.msdi import ABLATIONS, MSDIWeights

    if isinstance(terms, str) or not isinstance(terms, (list, tuple)) or not all(isinstance(t, str) for t in terms):
        raise ConfigError(f"off: expected a list of loss terms, e.g. [collision], got {terms!r}")
    if terms and given.get("prior_only"):
        raise ConfigError("prior_only skips the optimisation: it cannot be combined with off (--no-* switches)")
    names = [n for t in terms for n in ABLATIONS.get(t, (t,))]
    unknown = [n for n in names if not hasattr(MSDIWeights, f"lambda_{n}")]
    if unknown:
        raise ConfigError(
            f"off: no loss term {unknown[0]!r}; terms: {', '.join(ABLATIONS)} or single terms of "
            "msdi.weights (lambda_<term>)"
        )
    return {f"msdi.weights.lambda_{n}": 0.0 for n in names}


# name: (what it stands for, the rule that turns its value and the other given keys into dotted keys)
PRESETS: dict[str, tuple[str, Callable[[object, dict], dict]]] = {
    "seed": ("planning, sampling and the human's Gaussians (seed), and MSDI (msdi.seed unless given)", _seed),
    "off": (
        "loss terms at lambda = 0: ablation presets (msds, traj, smooth, collision, contacts) or single terms",
        _off,
    ),
}


def flatten(d: dict, prefix: str = "") -> dict:
    """A nested mapping of settings as dotted keys (``{"msdi": {"iterations": 5}}`` ->
    ``{"msdi.iterations": 5}``; the LLM endpoint's mapping stays whole)."""
    out = {}
    for k, v in d.items():
        if not isinstance(k, str):  # YAML reads a bare off / no / on / yes key as a boolean
            hint = ' (YAML reads a bare off as false: write "off": [...])' if k is False else ""
            raise ConfigError(f"{prefix}{k!r}: a setting's name must be text{hint}")
        if isinstance(v, dict) and k != "llm":
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def expand(given: dict) -> dict:
    """Dotted keys ``given``, with each preset replaced by the keys it stands for. A preset and a
    key it sets given with another value contradict each other: a :class:`ConfigError`."""
    out = {k: v for k, v in given.items() if k not in PRESETS}
    for name, (_, rule) in PRESETS.items():
        if name not in given:
            continue
        for k, v in rule(given[name], given).items():
            if k in out and out[k] != v:
                raise ConfigError(f"{name} sets {k} = {v!r}, but {k} is given as {out[k]!r}")
            out[k] = v
    return out


def merge(base, given: dict, where: str | None = None, runtime: bool = True, check: bool = True):
    """``base`` (GenerateOptions) with the dotted keys and presets ``given`` applied, each value
    checked against its field (type, bounds), then the whole checked (``validate``; ``check``
    False: not yet, more is to be merged): errors are one line naming the key, after ``where``
    (e.g. a batch file's line) if given. ``runtime`` False: keys of :data:`RUNTIME` are refused
    (a batch sets them). Presets expand within ``given`` ("seed" sets msdi.seed unless ``given``
    sets it), so a layer merged later (the command line over a ``--config`` file) wins."""
    from .generate import GenerateOptions

    at = f"{where}: " if where else ""
    try:
        flat = expand(flatten(given))
    except ConfigError as e:
        raise ConfigError(f"{at}{e}") from None
    if not runtime:
        for k in RUNTIME:
            if k in flat:
                raise ConfigError(f"{at}{k!r} is set by the batch (the job writes DIR/<id>/)")
    nested: dict = {}
    for key, value in flat.items():  # back to a nested mapping, checked against the fields
        node = nested
        *head, last = key.split(".")
        for i, part in enumerate(head):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):  # {"msdi": 5, "msdi.iterations": 3}
                where_ = ".".join(head[: i + 1])
                raise ConfigError(f"{at}{where_}: given as {node!r} and as {key!r}; give one of them")
        if isinstance(node.get(last), dict):  # {"msdi.iterations": 3, "msdi": 5}
            raise ConfigError(f"{at}{key}: given as {value!r} and by its own keys ({key}.*); give one of them")
        node[last] = value
    checked = from_plain(GenerateOptions, {"instruction": base.instruction, **nested}, where or "options")
    o = with_changes(base, {k: _get(checked, k) for k in flat})
    if not check:
        return o
    try:
        o.validate()
    except ValueError as e:
        raise ConfigError(f"{at}{e}") from None
    return o


def load_config(path: str, where: str | None = None):
    """GenerateOptions of a YAML file (a run's ``config.yaml`` or one written by hand, presets
    included), not yet validated (:func:`merge` with ``check=False``): what is given after it
    completes it."""
    from ..config import read_yaml
    from .generate import GenerateOptions

    where = where or path
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of settings, got {type(data).__name__}")
    return merge(GenerateOptions(str(data.get("instruction") or "")), data, where, check=False)


def _get(obj, path: str):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj
