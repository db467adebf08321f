"""Run configurations: the option dataclasses <-> YAML files <-> command-line options.

Every setting of a job lives once, as a dataclass field with its default and a trailing comment
(``GenerateOptions``, ``MSDIConfig``, ``MSDIWeights``, ...). From those fields:

- :func:`to_plain` / :func:`from_plain` turn options into nested dicts of plain values and back
  (unknown keys and wrong types are one-line errors naming the key), and :func:`dump_yaml` /
  :func:`load_yaml` write and read them as YAML — every run folder keeps its ``config.yaml``;
- :func:`add_field_options` adds one ``--path.to.field`` option per field to an argparse parser,
  with the field's comment as help and its default shown, and :func:`given` / :func:`with_changes`
  apply what the user typed on top of a configuration (flags win over ``--config``).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import io
import tokenize
import types
import typing

import yaml
from .errors import UserError


class ConfigError(UserError):
    """A configuration file or value does not fit the options."""


MAX_SEED = 2**32 - 1  # numpy's and torch's generators both take seeds up to here


# -- bounds, declared once beside the field ------------------------------------------------------------


def bounded(default=dataclasses.MISSING, *, ge=None, gt=None, le=None, max_len=None, factory=dataclasses.MISSING):
    """A dataclass field with its bounds (``ge``/``gt`` below, ``le`` above; ``max_len`` for text),
    which :func:`check_ranges` enforces wherever the options come from (command line, YAML, JSONL).

    >>> iterations: int = bounded(150, ge=0, le=100_000)  # Adam steps on X
    """
    meta = {"bounds": {k: v for k, v in (("ge", ge), ("gt", gt), ("le", le), ("max_len", max_len)) if v is not None}}
    if factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _describe(b: dict, integer: bool) -> str:
    num = lambda v: str(v) if isinstance(v, int) else f"{v:g}"  # noqa: E731
    kind = "an integer" if integer else "a finite number"
    lo = f"> {num(b['gt'])}" if "gt" in b else f">= {num(b['ge'])}" if "ge" in b else None
    hi = f"<= {num(b['le'])}" if "le" in b else None
    return kind + " " + " and ".join(x for x in (lo, hi) if x)


def violation(value, bounds: dict, tp=None) -> str | None:
    """What is wrong with ``value`` under a field's ``bounds`` (:func:`bounded`), e.g. "expected an
    integer >= 8 and <= 4096", or None when it is within them; a tuple's values are each checked."""
    if value is None:
        return None
    if "max_len" in bounds and isinstance(value, str):
        return (
            f"{len(value)} characters; at most {bounds['max_len']} are allowed"
            if len(value) > bounds["max_len"]
            else None
        )
    if isinstance(value, (tuple, list)):
        return next((v for v in (violation(x, bounds) for x in value) if v), None)
    integer = tp is int or (tp is None and isinstance(value, int) and not isinstance(value, bool))
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
        return f"expected {_describe(bounds, integer)}"
    import math

    ok = math.isfinite(value) and all(
        (
            ("ge" not in bounds) or value >= bounds["ge"],
            ("gt" not in bounds) or value > bounds["gt"],
            ("le" not in bounds) or value <= bounds["le"],
        )
    )
    return None if ok else f"expected {_describe(bounds, integer)}"


def check_value(name: str, value, bounds: dict, tp=None) -> None:
    """One field's bounds; a violation is a one-line :class:`ConfigError` naming ``name``."""
    wrong = violation(value, bounds, tp)
    if wrong is None:
        return
    if wrong.startswith("expected"):
        raise ConfigError(f"{name} = {value!r}: {wrong}")
    raise ConfigError(f"{name}: {wrong}")


def check_ranges(obj, prefix: str = "") -> None:
    """Every bounded field of the (nested) dataclass ``obj`` within its bounds (:func:`bounded`)."""
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            check_ranges(value, f"{prefix}{f.name}.")
        elif "bounds" in f.metadata:
            check_value(prefix + f.name, value, f.metadata["bounds"], _optional(hints[f.name])[0])


# -- YAML with limits -------------------------------------------------------------------------------------

YAML_MAX_BYTES = 1 << 20  # a configuration is a page of settings, not a data set
YAML_MAX_DEPTH = 32


class _LimitedLoader(yaml.SafeLoader):
    """PyYAML's safe loader without aliases (a "billion laughs" file expands them exponentially;
    mi_msdi never writes them) and with a nesting limit (the composer recurses per level)."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.events.AliasEvent):
            mark = self.peek_event().start_mark
            raise yaml.YAMLError(f"line {mark.line + 1}: YAML aliases (*name) are not accepted in configuration files")
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > YAML_MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise yaml.YAMLError(f"line {mark.line + 1}: nested deeper than {YAML_MAX_DEPTH} levels")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def read_yaml(path: str):
    """The data of a YAML file, read with limits (size, nesting, no aliases); a missing,
    binary, oversized or malformed file is a one-line :class:`ConfigError` naming it."""
    try:
        with open(path, "rb") as f:
            raw = f.read(YAML_MAX_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"{path}: configuration file not found") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the configuration file ({e.strerror or e})") from None
    if len(raw) > YAML_MAX_BYTES:
        raise ConfigError(f"{path}: larger than {YAML_MAX_BYTES >> 20} MiB; a configuration file is a page of settings")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(
            f"{path}: not a text file (not UTF-8); give a YAML configuration such as RUN/config.yaml"
        ) from None
    if "\x00" in text:
        raise ConfigError(f"{path}: not a text file (it holds NUL bytes); give a YAML configuration")
    try:
        return yaml.load(text, Loader=_LimitedLoader)  # noqa: S506  (a SafeLoader subclass)
    except RecursionError:
        raise ConfigError(f"{path}: not a readable YAML file (nested too deeply)") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not a readable YAML file ({' '.join(str(e).split())[:300]})") from None


def field_help(cls) -> dict[str, str]:
    """Field name -> its help in the class body: the comment at the end of its line, else the
    comment lines right above it ('' if neither); fields inherited from a dataclass base carry the
    base's comments."""
    out = {}
    names = {f.name for f in dataclasses.fields(cls)}
    for klass in reversed([k for k in cls.__mro__ if dataclasses.is_dataclass(k)]):  # a subclass's own last
        try:
            src = inspect.getsource(klass)
        except (OSError, TypeError):
            continue
        line_field, above, block = {}, {}, []
        for tok in tokenize.generate_tokens(io.StringIO(src).readline):
            if tok.type == tokenize.COMMENT and tok.start[1] == 4:  # a comment line of the class body
                block.append(tok.string.lstrip("#").strip())
            elif (
                tok.type == tokenize.NAME
                and tok.string in names
                and tok.start[1] == 4
                and tok.start[0] not in line_field
            ):
                line_field[tok.start[0]] = tok.string
                above[tok.string], block = " ".join(block), []
            elif tok.type == tokenize.COMMENT and tok.start[0] in line_field:
                out[line_field[tok.start[0]]] = tok.string.lstrip("#").strip()
            elif tok.type not in (tokenize.NL, tokenize.COMMENT, tokenize.INDENT, tokenize.DEDENT):
                block = [] if tok.type != tokenize.NEWLINE else block
        for name, text in above.items():
            if text and not out.get(name):
                out[name] = text
    return out


def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def _optional(tp):
    """(inner type, whether None is allowed) of ``X | None``."""
    args = typing.get_args(tp)
    if (typing.get_origin(tp) in (typing.Union, types.UnionType)) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return (rest[0] if len(rest) == 1 else tp), True
    return tp, False


def to_plain(obj):
    """A dataclass (nested) -> dict of plain YAML values (tuples become lists)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    return obj


def _convert(tp, value, where: str):
    inner, nullable = _optional(tp)
    if value is None:
        if nullable:
            return None
        raise ConfigError(f"{where}: null is not allowed here")
    if dataclasses.is_dataclass(inner):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping of {inner.__name__} fields, got {value!r}")
        return from_plain(inner, value, where)
    origin = typing.get_origin(inner)
    if origin is typing.Literal:
        if value not in typing.get_args(inner):
            raise ConfigError(f"{where}: expected one of {', '.join(map(repr, typing.get_args(inner)))}, got {value!r}")
        return value
    if origin is tuple:
        items = typing.get_args(inner)
        if not isinstance(value, (list, tuple)) or len(value) != len(items):
            raise ConfigError(f"{where}: expected a list of {len(items)} values, got {value!r}")
        return tuple(_convert(t, v, f"{where}[{i}]") for i, (t, v) in enumerate(zip(items, value)))
    if inner is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if inner is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if inner is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if inner is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def from_plain(cls, data: dict, where: str = "config"):
    """Nested dict -> ``cls``; missing fields keep their defaults."""
    hints = _hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = [k for k in data if k not in names]
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown setting; {where} has {', '.join(names)}")
    meta = {f.name: f.metadata.get("bounds") for f in dataclasses.fields(cls)}
    values = {}
    for k, v in data.items():
        values[k] = _convert(hints[k], v, f"{where}.{k}")
        if meta.get(k):
            check_value(f"{where}.{k}", values[k], meta[k], _optional(hints[k])[0])
    return cls(**values)


def dump_yaml(obj, drop: tuple[str, ...] = ()) -> str:
    plain = {k: v for k, v in to_plain(obj).items() if k not in drop}
    return yaml.safe_dump(plain, sort_keys=False, default_flow_style=None, width=100)


def load_yaml(cls, path: str, where: str | None = None):
    """Read a YAML configuration of ``cls``; errors name the file and the key."""
    where = where or path
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of settings, got {type(data).__name__}")
    return from_plain(cls, data, where)


def with_changes(obj, changes: dict):
    """A copy of the dataclass ``obj`` with ``changes`` ({'a.b': value} dotted paths) applied."""
    nested: dict = {}
    for path, value in changes.items():
        head, _, rest = path.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            nested[head] = value
    out = {}
    for k, v in nested.items():
        if isinstance(v, dict) and dataclasses.is_dataclass(getattr(obj, k)):
            out[k] = with_changes(getattr(obj, k), v)
        else:
            out[k] = v
    return dataclasses.replace(obj, **out)


SKIP = object()  # argparse default of the generated options: "not given"


def _cli_type(tp):
    inner, _ = _optional(tp)
    if typing.get_origin(inner) is tuple:
        args = typing.get_args(inner)
        open_ended = len(args) == 2 and args[1] is Ellipsis  # tuple[T, ...]: any number of values
        kind = args[0] if open_ended else float
        n = None if open_ended else len(args)

        def parse(text):
            try:
                vals = tuple(kind(v.strip()) for v in text.split(",") if v.strip())
            except ValueError:
                vals = None
            if vals is None or (n is not None and len(vals) != n) or not vals:
                what = f"{n} comma-separated numbers" if n else f"comma-separated {kind.__name__} values"
                raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
            return vals

        return parse
    if inner in (int, float, str):
        return inner
    return None


def _bounded_type(parse, bounds: dict, tp):
    """An argparse type: ``parse``, then the field's ``bounds`` (argparse names the flag)."""

    def check(text):
        value = parse(text)
        wrong = violation(value, bounds, tp)
        if wrong is not None:
            raise argparse.ArgumentTypeError(f"{text}: {wrong}")
        return value

    check.__name__ = getattr(parse, "__name__", "value")
    return check


def shown_default(value) -> str:
    """A default as ``--help`` shows it: none, on/off, comma-separated tuples."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "on" if value else "off"
    return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)


def add_field_options(
    parser: argparse.ArgumentParser, cls, prefix: str = "", skip: tuple[str, ...] = (), defaults=None
) -> list[str]:
    """One option per (nested) field of ``cls``: ``--<prefix><name>`` (underscores as hyphens),
    dest the dotted path, help = the field's comment and its default. Fields in ``skip`` (dotted
    paths), nested optional dataclasses and fields of other types are left out. Returns the
    dotted paths added; their values are :data:`SKIP` unless given (see :func:`given`)."""
    defaults = defaults if defaults is not None else cls()
    helps, hints, added = field_help(cls), _hints(cls), []
    for f in dataclasses.fields(cls):
        path = prefix + f.name
        if path in skip or not f.init:
            continue
        tp = hints[f.name]
        inner, nullable = _optional(tp)
        if dataclasses.is_dataclass(inner):
            if not nullable:
                added += add_field_options(parser, inner, path + ".", skip, getattr(defaults, f.name))
            continue
        default = getattr(defaults, f.name)
        text = helps.get(f.name) or f.name.replace("_", " ")
        if default is not None or "(none:" not in text:  # "(none: ...)" already says what the default does
            text += f" (default: {shown_default(default)})"
        text = text.replace("%", "%%")
        flag = "--" + path.replace("_", "-")
        if inner is bool:
            parser.add_argument(flag, dest=path, action=argparse.BooleanOptionalAction, default=SKIP, help=text)
        elif typing.get_origin(inner) is typing.Literal:  # a fixed set of values: argparse lists them
            choices = typing.get_args(inner)
            parser.add_argument(flag, dest=path, type=type(choices[0]), choices=choices, default=SKIP, help=text)
        elif _cli_type(tp) is not None:
            parse = _cli_type(tp)
            if f.metadata.get("bounds"):  # the field's bounds at parse time too, so the error names the flag
                parse = _bounded_type(parse, f.metadata["bounds"], inner)
            parser.add_argument(flag, dest=path, type=parse, default=SKIP, help=text, metavar=f.name.upper())
        else:
            continue
        added.append(path)
    return added


def given(args: argparse.Namespace, paths: list[str]) -> dict:
    """The generated options the user typed: {dotted path: value}."""
    return {p: getattr(args, p) for p in paths if getattr(args, p) is not SKIP}
