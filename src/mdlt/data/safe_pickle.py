"""A restricted unpickler for data-set files.

AIST++ ships its annotations as pickles, and SMPL its model files. A pickle can name any importable
callable and have it called while loading, so a downloaded file could run arbitrary code. `load`
accepts exactly what these files contain: plain containers (dict, list, tuple, str, numbers, bytes)
and numpy arrays, dtypes and scalars; with `sparse=True` (SMPL's joint regressor) also scipy's CSC/CSR
matrices, which are never constructed: their stored arrays are read into a stand-in and returned as a
dense numpy array. Anything else is refused before it is constructed.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

# (module, name) pairs a numpy array pickle needs, under numpy 1.x and 2.x module names.
_ALLOWED = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("_codecs", "encode"),  # bytes in protocol-2 pickles written by Python 3 (a pure string function)
}
# scipy sparse matrices as SMPL model files hold them (old and new module names) -> their format.
_SPARSE = {
    (module, f"{fmt}_matrix"): fmt
    for fmt in ("csc", "csr")
    for module in (f"scipy.sparse.{fmt}", f"scipy.sparse._{fmt}")
}


class _SparseStandIn:
    """Takes a pickled CSC/CSR matrix's state (its arrays) instead of constructing the matrix."""

    format = ""

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def dense(self, source: str) -> Any:
        import numpy as np

        try:
            state = dict(self.state)
            data, indices, indptr = (np.asarray(state[k]) for k in ("data", "indices", "indptr"))
            rows, cols = (int(n) for n in state.get("_shape", state.get("shape")))
            out = np.zeros((rows, cols) if self.format == "csr" else (cols, rows), dtype=data.dtype)
            for major in range(len(indptr) - 1):
                span = slice(int(indptr[major]), int(indptr[major + 1]))
                out[major, indices[span]] = data[span]
        except (AttributeError, KeyError, TypeError, ValueError, IndexError) as err:
            raise ValueError(f"{source}: a sparse matrix in the pickle is malformed ({type(err).__name__})") from err
        return out if self.format == "csr" else out.T


def _densify(value: Any, source: str) -> Any:
    if isinstance(value, _SparseStandIn):
        return value.dense(source)
    if isinstance(value, dict):
        return {k: _densify(v, source) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_densify(v, source) for v in value)
    return value


class UnsafePickleError(ValueError):
    """Raised when a pickle asks for anything but numpy arrays and plain containers."""


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BufferedIOBase, source: str, sparse: bool) -> None:
        super().__init__(file, encoding="latin1")
        self._source = source
        self._sparse = sparse

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        if self._sparse and (module, name) in _SPARSE:
            return type(name, (_SparseStandIn,), {"format": _SPARSE[module, name]})
        if module.startswith("chumpy"):
            raise UnsafePickleError(
                f"{self._source}: refused to load: the pickle holds chumpy objects "
                f"({module}.{name}); use the chumpy-free model file"
            )
        raise UnsafePickleError(
            f"{self._source}: refused to load: the pickle asks for {module}.{name}; "
            "only numpy arrays and plain containers are accepted"
        )


def load(path: str | Path, sparse: bool = False) -> Any:
    """Load a pickle that may hold only numpy arrays and plain containers (and, with `sparse`, scipy
    CSC/CSR matrices, returned as dense arrays).

    Raises FileNotFoundError if `path` does not exist, UnsafePickleError if the pickle names any
    other callable, and ValueError if the file is empty or truncated.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    data = path.read_bytes()
    if not data:
        raise ValueError(f"{path}: empty file, expected a pickle")
    try:
        return _densify(_RestrictedUnpickler(io.BytesIO(data), str(path), sparse).load(), str(path))
    except UnsafePickleError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError, KeyError) as err:
        raise ValueError(f"{path}: not a readable pickle ({type(err).__name__}: {err})") from err
