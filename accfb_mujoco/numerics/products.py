"""einsum without numpy's Python-level dispatch, for the small products taken at every sample.

``np.einsum(subscripts, *operands)`` with its default ``optimize=False`` hands its arguments
straight to numpy's C function ``c_einsum``, after about half a microsecond of Python (the
``__array_function__`` dispatch and the keyword checks). A streaming estimator takes several such
products per sample on arrays of a few dozen entries, where that half microsecond is a third of
each product's cost. :func:`einsum` is ``c_einsum`` itself: the same function on the same
arguments, so the same bits as ``np.einsum``. It takes ndarrays only (no ``optimize``, no
``__array_function__`` overrides); numpy versions without ``c_einsum`` get ``np.einsum``.

Examples
--------
>>> import numpy as np
>>> from accfb_mujoco.numerics.products import einsum
>>> A, x = np.arange(6.0).reshape(2, 3), np.ones((4, 3))
>>> bool(np.array_equal(einsum("ij,rj->ri", A, x), np.einsum("ij,rj->ri", A, x)))
True
"""

from __future__ import annotations

import numpy as np

try:
    from numpy._core.multiarray import c_einsum as einsum
except ImportError:  # pragma: no cover - numpy < 2 names the module numpy.core
    try:
        from numpy.core.multiarray import c_einsum as einsum
    except ImportError:
        einsum = np.einsum

__all__ = ["einsum"]
