"""MATLAB ``.mat`` files read into one nesting, whatever their version, and the field helpers.

MATLAB v5 files go through ``scipy.io.loadmat(squeeze_me=True, struct_as_record=False)``; v7.3 files
(HDF5, which loadmat cannot read: some ObjectNet3D files are) through h5py, converted into the same
nesting: a struct is a ``mat_struct`` with attribute access, a struct array or cell an object array
(a bare element when it has one), a char array a ``str``, numbers a squeezed array, anything empty a
size-0 array. The helpers absorb what that nesting does to MATLAB data: a one-element struct array
is a bare struct, empty fields are size-0 arrays (tested with ``.size``, never by truthiness; NumPy
2 refuses ``bool`` of an empty array), logicals arrive as uint8 or doubles.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np
import scipy.io
from scipy.io.matlab import mat_struct

from shapepose.errors import DataError

HDF5_SKIP = ("#refs#", "#subsystem#")


def load_mat(path: Path, variable: str) -> dict[str, Any]:
    """The variables of a .mat file (v5 or v7.3); any failure becomes a one-line DataError naming
    the file and the ``variable`` it was read for."""
    try:
        return scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    except NotImplementedError:  # scipy's answer to a v7.3 (HDF5) file
        return _load_hdf5(path)
    except Exception as exc:  # scipy raises many types for damaged files; report them all as one
        raise unreadable_mat(path, variable, exc) from None


def unreadable_mat(path: Path, variable: str, exc: Exception) -> DataError:
    """The one-line error for a .mat file that scipy cannot read."""
    reason = str(exc).splitlines()[0] if str(exc) else ""
    return DataError(f"{path}: variable '{variable}': not a readable MATLAB v5 .mat file, truncated "
                     f"or damaged ({type(exc).__name__}: {reason})")


def variable_sizes(path: Path, variable: str) -> dict[str, int]:
    """Number of elements of each variable, read from the header only where the version allows."""
    try:
        return {name: int(np.prod(shape)) for name, shape, _ in scipy.io.whosmat(path)}
    except NotImplementedError:
        return {name: int(np.size(value)) if not isinstance(value, mat_struct) else 1
                for name, value in _load_hdf5(path).items()}
    except Exception as exc:  # same failure modes as loadmat
        raise unreadable_mat(path, variable, exc) from None


def _load_hdf5(path: Path) -> dict[str, Any]:
    try:
        with h5py.File(path, "r") as f:
            return {name: _hdf5_value(f[name], f) for name in f if name not in HDF5_SKIP}
    except (OSError, KeyError, ValueError) as exc:
        raise DataError(f"{path}: not a readable MATLAB v7.3 (HDF5) .mat file "
                        f"({type(exc).__name__}: {exc})") from None


def _squeezed(items: np.ndarray) -> Any:
    """An object array as loadmat's ``squeeze_me`` leaves it: the bare element when it has one."""
    return items.flat[0] if items.size == 1 else items.squeeze()


def _hdf5_value(node: h5py.Group | h5py.Dataset, f: h5py.File) -> Any:
    """One MATLAB v7.3 value in the loadmat nesting. MATLAB stores arrays column-major, so h5py
    sees every shape reversed; a struct array is a group whose fields are arrays of references
    without a MATLAB_class (a cell is such an array with MATLAB_class 'cell')."""
    kind = node.attrs.get("MATLAB_class", b"")
    kind = kind.decode() if isinstance(kind, bytes) else str(kind)
    if isinstance(node, h5py.Group):
        fields = list(node)
        if any("MATLAB_class" not in node[name].attrs for name in fields):
            refs = {name: node[name][()].T for name in fields}
            shape = next(iter(refs.values())).shape
            items = np.empty(int(np.prod(shape)), dtype=object)
            for k in range(items.size):
                items[k] = _struct({name: _hdf5_value(f[refs[name].flat[k]], f)
                                    for name in fields})
            return _squeezed(items.reshape(shape))
        return _struct({name: _hdf5_value(node[name], f) for name in fields})
    if node.attrs.get("MATLAB_empty", 0):
        return "" if kind == "char" else np.zeros((0,))
    data = node[()]
    if kind == "cell":
        refs = data.T
        items = np.empty(refs.size, dtype=object)
        for k, ref in enumerate(refs.flat):
            items[k] = _hdf5_value(f[ref], f)
        return _squeezed(items.reshape(refs.shape))
    if kind == "char":
        return "".join(chr(c) for c in np.asarray(data).T.ravel())
    return np.asarray(data).T.squeeze()


def _struct(values: dict[str, Any]) -> mat_struct:
    struct = mat_struct()
    struct._fieldnames = list(values)
    for name, value in values.items():
        setattr(struct, name, value)
    return struct


# --- fields --------------------------------------------------------------------------------------

def is_empty(value: Any) -> bool:
    """MATLAB's ``isempty``: None, a size-0 array or an empty string."""
    return value is None or (isinstance(value, np.ndarray) and value.size == 0) or (
        isinstance(value, str) and value == "")


def field_of(struct: Any, name: str) -> Any:
    """A struct field, or None when the field is absent or empty."""
    value = getattr(struct, name, None) if isinstance(struct, mat_struct) else None
    return None if is_empty(value) else value


def elements(value: Any) -> list[Any]:
    """The elements of a struct array or cell (a bare struct when it has one element; [] when
    empty)."""
    if is_empty(value):
        return []
    if isinstance(value, mat_struct):
        return [value]
    return list(np.asarray(value, dtype=object).ravel())


def numbers(value: Any, where: str, size: int | None = None) -> np.ndarray:
    """A field as a flat float64 vector (of ``size`` elements when given)."""
    try:
        out = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise DataError(f"{where}: expected numbers, got {value!r}") from None
    if size is not None and out.size != size:
        raise DataError(f"{where}: expected {size} number(s), got {out.size}")
    return out


def scalar(value: Any, where: str) -> float:
    """A field holding one number."""
    return float(numbers(value, where, 1)[0])


def text(value: Any) -> str:
    """A char field as ``str`` ('' when empty)."""
    if is_empty(value):
        return ""
    return value if isinstance(value, str) else str(np.asarray(value).ravel()[0])
