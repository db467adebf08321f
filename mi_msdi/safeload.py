"""Reading model files without running code from them: the one place mi_msdi unpickles.

A pickle is a program: loading one with :func:`pickle.load` or ``torch.load(weights_only=False)``
calls whatever callables the file names (``os.system``, ``subprocess.Popen``, ...). Every model
file mi_msdi reads (its own priors and checkpoints, official MDM, VPoser and SMPL-X files, the
run checkpoints of ``--resume``) goes through this module, which admits data, never callables:

- :func:`load_torch`: ``torch.load(weights_only=True)`` (torch's own restricted unpickler:
  tensors, storages, plain containers and numbers). A Lightning checkpoint (official VPoser v2
  ``.ckpt``) also pickles training bookkeeping — callback states, hyper-parameter ``DotMap`` /
  ``Namespace`` objects: classes from the modules in :data:`INERT_MODULES` are read as inert
  :class:`Opaque` records (their state is kept as data; the real class is never imported or
  called), and numpy arrays through numpy's own reconstructors. Any other global in the file
  is refused before a byte is unpickled, with the name it asked for.
- :func:`load_pickle`: a ``.pkl`` (official SMPL-X / SMPL model files, Python 2 pickles read
  with ``latin1``) through a :class:`pickle.Unpickler` whose ``find_class`` admits numpy arrays
  and dtypes, scipy sparse matrices (read as :class:`SparseRecord`, densified by
  :func:`to_array`) and chumpy arrays (read as :class:`Opaque`, their ``x`` array kept);
  nothing else.
- :func:`load_npz`: ``numpy.load(allow_pickle=False)``; an object array is refused.

Errors are :class:`UnsafeFileError` (a ``ValueError``: the CLI prints it as one line), naming
the file and the global it asked for.
"""

from __future__ import annotations

import collections
import io
import pickle
import zipfile

import numpy as np
from .errors import UserError


class UnsafeFileError(UserError):
    """A model file asks to run code (or cannot be read as data)."""


#: modules whose classes a Lightning checkpoint pickles as bookkeeping; read as inert records
INERT_MODULES = (
    "pytorch_lightning",
    "lightning",
    "lightning_fabric",
    "dotmap",
    "omegaconf",
    "argparse",
    "pathlib",
    "typing",
    "collections",
    "enum",
    "datetime",
    "torchmetrics",
)

#: numpy's array / dtype reconstructors (construct data, run nothing else)
_NUMPY = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
}


class Opaque:
    """The inert stand-in for a class a file names but mi_msdi never imports: it accepts any
    constructor arguments and state and keeps them as data (``args``, ``state``, ``x`` for a
    chumpy array's value)."""

    qualname = "?"

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs, self.state = args, kwargs, None

    def __setstate__(self, state):
        self.state = state
        if isinstance(state, dict):
            self.__dict__.update(
                {k: v for k, v in state.items() if isinstance(k, str) and k not in ("args", "kwargs", "state")}
            )

    def __repr__(self) -> str:
        return f"<inert {self.qualname}>"


def _opaque_class(module: str, name: str) -> type:
    return type(name, (Opaque,), {"qualname": f"{module}.{name}", "__module__": __name__})


class SparseRecord(Opaque):
    """A scipy sparse matrix read as data (``format``: csc, csr or coo); :meth:`toarray` densifies."""

    fmt = "csc"

    def toarray(self) -> np.ndarray:
        d = self.__dict__
        shape = tuple(int(s) for s in (d.get("_shape") or d.get("shape")))
        out = np.zeros(shape, dtype=np.asarray(d["data"]).dtype)
        data = np.asarray(d["data"])
        if self.fmt == "coo":
            row = np.asarray(d.get("row", d.get("coords", [None, None])[0]))
            col = np.asarray(d.get("col", d.get("coords", [None, None])[1]))
            np.add.at(out, (row, col), data)
            return out
        indices, indptr = np.asarray(d["indices"]), np.asarray(d["indptr"])
        major = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
        if self.fmt == "csc":
            np.add.at(out, (indices, major), data)
        else:
            np.add.at(out, (major, indices), data)
        return out


def _sparse_class(name: str) -> type | None:
    for fmt in ("csc", "csr", "coo"):
        if name.startswith(fmt + "_"):
            return type(name, (SparseRecord,), {"fmt": fmt, "qualname": f"scipy.sparse.{name}"})
    return None


def to_array(value) -> np.ndarray:
    """A model file's array as numpy: arrays as they are, sparse records densified, chumpy
    records by their value ``x``."""
    if isinstance(value, SparseRecord):
        return value.toarray()
    if isinstance(value, Opaque):
        if "x" in value.__dict__:
            return np.asarray(value.__dict__["x"])
        raise UnsafeFileError(f"{value!r} holds no array")
    return np.asarray(value)


def _refusal(path: str, what: str, name: str) -> UnsafeFileError:
    return UnsafeFileError(
        f"{path}: refused to load the {what}: it asks to call {name}, and mi_msdi never runs "
        f"code from model files; use a file that holds only weights"
    )


# -- plain pickles (SMPL-X .pkl) ----------------------------------------------------------------------


class _DataUnpickler(pickle.Unpickler):
    def __init__(self, f, path: str, what: str):
        super().__init__(f, encoding="latin1")
        self._path, self._what = path, what

    def find_class(self, module: str, name: str):
        if (module, name) in _NUMPY:
            return super().find_class(module, name)
        if module in ("builtins", "__builtin__") and name in ("set", "frozenset", "object"):
            return {"set": set, "frozenset": frozenset, "object": object}[name]
        if module == "_codecs" and name == "encode":  # protocol-2 bytes: encode(text, "latin1")
            import _codecs

            return _codecs.encode
        if module in ("copy_reg", "copyreg") and name == "_reconstructor":
            return _reconstructor
        if module == "collections" and name == "OrderedDict":
            from collections import OrderedDict

            return OrderedDict
        if module.startswith("scipy.sparse") and (cls := _sparse_class(name)) is not None:
            return cls
        if module.split(".")[0] == "chumpy":
            return _opaque_class(module, name)
        raise _refusal(self._path, self._what, f"{module}.{name}")


def _reconstructor(cls, base, state):
    """``copyreg._reconstructor`` for the records :class:`_DataUnpickler` admits: a bare record,
    its state set by the pickle's BUILD."""
    if isinstance(cls, type) and issubclass(cls, Opaque):
        return cls()
    raise UnpicklingRefused(f"copyreg._reconstructor of {cls!r}")


class UnpicklingRefused(pickle.UnpicklingError):
    pass


def load_pickle(path: str, what: str = "model file", fileobj=None):
    """A ``.pkl`` (or ``fileobj``'s pickle stream) read as data (see the module docstring);
    raises :class:`UnsafeFileError`."""
    try:
        if fileobj is not None:
            return _DataUnpickler(fileobj, path, what).load()
        with open(path, "rb") as f:
            return _DataUnpickler(f, path, what).load()
    except UnsafeFileError:
        raise
    except UnpicklingRefused as e:
        raise _refusal(path, what, str(e)) from None
    except OSError as e:
        raise UnsafeFileError(f"{path}: cannot read the {what} ({e.strerror or e})") from None
    except Exception as e:  # noqa: BLE001  (any decoding failure of untrusted bytes)
        raise UnsafeFileError(
            f"{path}: not a readable {what} ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
        ) from None


# -- torch files ----------------------------------------------------------------------------------------


def _numpy_globals() -> list:
    """numpy's reconstructors under both module paths a file may name (numpy 1 and 2)."""
    try:
        from numpy._core import multiarray
    except ImportError:  # numpy 1
        from numpy.core import multiarray
    out = [np.ndarray, np.dtype]
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        out += [(multiarray._reconstruct, f"{mod}._reconstruct"), (multiarray.scalar, f"{mod}.scalar")]
    out += [
        (type(np.dtype(t)), f"numpy.dtypes.{type(np.dtype(t)).__name__}")
        for t in ("f2", "f4", "f8", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "?")
    ]
    return out


#: plain value types (a ``defaultdict(list)`` and its factory, ...): constructing them runs nothing
_PLAIN_TYPES = (
    list,
    dict,
    set,
    frozenset,
    tuple,
    int,
    float,
    complex,
    str,
    bytes,
    bool,
    slice,
    range,
    collections.OrderedDict,
    collections.defaultdict,
    collections.Counter,
    collections.deque,
)


def load_torch(path, what: str = "checkpoint"):
    """``torch.load`` of a file (a path or bytes) as data only; raises :class:`UnsafeFileError`."""
    import torch

    name = path if isinstance(path, str) else "<bytes>"
    src = (lambda: io.BytesIO(path)) if isinstance(path, (bytes, bytearray)) else (lambda: path)
    try:
        try:
            return torch.load(src(), map_location="cpu", weights_only=True)
        except pickle.UnpicklingError:
            pass  # names a global torch does not admit: look at which
        try:
            unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(src())
        except (RuntimeError, zipfile.BadZipFile, ValueError):
            unsafe = None  # a legacy (non-zip) file: torch cannot list its globals statically
        if unsafe is None:
            raise UnsafeFileError(
                f"{name}: refused to load the {what}: a legacy torch file that names globals torch "
                f"does not admit as data; re-save it with torch.save in a current torch"
            )
        numpy_names = {f"{m}.{n}" for m, n in _NUMPY} | {f"numpy.dtypes.{t}" for t in dir(np.dtypes)}
        plain = {f"{t.__module__}.{t.__name__}": t for t in _PLAIN_TYPES}
        allowed: list = _numpy_globals() + [(t, n) for n, t in plain.items()]
        for full in unsafe:
            module, _, cls = full.rpartition(".")
            if full in numpy_names or full in plain:
                continue
            if module.split(".")[0] not in INERT_MODULES or not cls[:1].isupper():
                raise _refusal(name, what, full)
            allowed.append((_opaque_class(module, cls), full))
        with torch.serialization.safe_globals(allowed):
            return torch.load(src(), map_location="cpu", weights_only=True)
    except UnsafeFileError:
        raise
    except OSError as e:
        raise UnsafeFileError(f"{name}: cannot read the {what} ({e.strerror or e})") from None
    except Exception as e:  # noqa: BLE001  (any decoding failure of untrusted bytes)
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UnsafeFileError(f"{name}: not a readable {what} ({msg[:200]})") from None


# -- numpy archives -------------------------------------------------------------------------------------


def load_npz(path: str, what: str = "archive") -> dict:
    """Every array of an ``.npz``: plain arrays with ``allow_pickle=False``; an object array
    (official SMPL-X ``.npz`` files hold dicts such as ``joint2num`` that way) through the same
    data-only unpickler as :func:`load_pickle`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {}
            for k in z.files:
                try:
                    out[k] = z[k]
                except ValueError as e:
                    if "allow_pickle" not in str(e):
                        raise
                    with z.zip.open(k + ".npy") as f:
                        version = np.lib.format.read_magic(f)
                        fmt = np.lib.format
                        (fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0)(f)
                        out[k] = load_pickle(path, f"{what} (its member {k!r})", fileobj=f)
            return out
    except UnsafeFileError:
        raise
    except OSError as e:
        raise UnsafeFileError(f"{path}: cannot read the {what} ({e.strerror or e})") from None
    except ValueError as e:
        raise UnsafeFileError(f"{path}: not a readable {what} ({e})") from None
    except Exception as e:  # noqa: BLE001
        raise UnsafeFileError(f"{path}: not a readable {what} ({type(e).__name__}: {e})") from None


def read_state_dict(path: str, error: type[Exception], what: str) -> dict:
    """The state dict of a torch checkpoint (a Lightning ``{"state_dict": ...}`` unwrapped), read
    as data only (:func:`load_torch`); an unreadable or hostile file or another payload raises
    ``error`` naming ``path`` and ``what`` it should be."""
    try:
        ck = load_torch(path, what)
    except UnsafeFileError as e:
        raise error(str(e)) from None
    if isinstance(ck, dict) and isinstance(ck.get("state_dict"), dict):
        ck = ck["state_dict"]
    if not isinstance(ck, dict):
        raise error(f"{path}: expected a state dict ({what})")
    return ck
