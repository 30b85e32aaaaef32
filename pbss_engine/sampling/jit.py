"""The compiled kernels' shared parts: the ``@kernel`` decorator and its cache check, and the
float32 primitives every point kernel uses (a fused multiply-add, a hand transform of one point,
a lateral bin index).

Every kernel is single-threaded numba (``njit(cache=True, nogil=True)``) and keeps numpy's float32
arithmetic: thresholds come in rounded to float32 (:func:`f32`, as numpy rounds a Python float met
by a float32 array), points are visited in the order the numpy code stored them, and the hand
transforms use the fused multiply-adds of OpenBLAS's sgemm, so the kernels equal the numpy
expressions they replace bit for bit. Each has a plain-numpy reference in
``tests/test_sampling_kernels.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numba.extending
import numpy as np

_Fn = TypeVar("_Fn", bound=Callable[..., Any])

KERNELS: list[Any] = []  # every kernel, for :func:`kernels_cached`


def kernel(f: _Fn) -> _Fn:
    """``numba.njit(cache=True, nogil=True)``: compiled once per machine (cached in __pycache__),
    no threads of its own, the Python signature kept for the type checker."""
    k = numba.njit(cache=True, nogil=True)(f)
    KERNELS.append(k)
    return cast(_Fn, k)


def kernels_cached() -> bool | None:
    """Whether every sampler kernel is compiled in this process or has an entry in numba's
    on-disk cache for the current source (False: the next sampling compiles, ~10 s); None when
    numba's cache cannot be inspected."""
    try:
        for k in KERNELS:
            if not k.signatures and not k._cache._cache_file._load_index():
                return False
    except Exception:  # numba internals differ: do not guess
        return None
    return True


def f32(*v: float) -> tuple[np.float32, ...]:
    """Thresholds for the kernels, rounded as numpy rounds a Python float met by a float32 array."""
    return tuple(np.float32(x) for x in v)


@numba.extending.intrinsic
def fma32(typingctx, a, b, c):  # type: ignore[no-untyped-def]
    """a·b + c rounded once (float32): how OpenBLAS's sgemm accumulates, so that the kernels'
    transforms equal numpy's matrix products bit for bit."""
    sig = numba.types.float32(numba.types.float32, numba.types.float32, numba.types.float32)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.fma(*args)

    return sig, codegen


@kernel
def hand_coordinate(w, g, axis, q, p):
    """One hand-frame coordinate [m] of one point: w[g, axis] · q[:, p], as sgemm computes it
    (fused products in order). w: (groups, 3, 4) float32 hand transforms, rows x, y, z of
    [R | −R·origin]; q: (4, n) float32 homogeneous cloud, object frame [m]; axis 0, 1, 2 = x, y, z."""
    acc = w[g, axis, 0] * q[0, p]
    acc = fma32(w[g, axis, 1], q[1, p], acc)
    acc = fma32(w[g, axis, 2], q[2, p], acc)
    return fma32(w[g, axis, 3], q[3, p], acc)


@kernel
def hand_axis_row(w, g, axis, q, out):
    """out[p] = one hand-frame coordinate [m] of every point p in group g (:func:`hand_coordinate`,
    axis 0, 1, 2 = x, y, z), written as one loop the compiler vectorises. out: (n,) float32, filled
    in place."""
    w0, w1, w2, w3 = w[g, axis, 0], w[g, axis, 1], w[g, axis, 2], w[g, axis, 3]
    for p in range(q.shape[1]):
        out[p] = fma32(w3, q[3, p], fma32(w2, q[2, p], fma32(w1, q[1, p], w0 * q[0, p])))


@kernel
def lateral_bin(y: Any, y0: Any, inv_bin: Any, top: Any) -> int:
    """The lateral bin of hand-frame y [m] (float32): ⌊(y − y0)·inv_bin⌋ clamped to [0, top]
    (top = bins − 1 as float32), computed in float32 as numpy's ``floor`` of the float32 array."""
    v = (y - y0) * inv_bin
    if v < 0.0:
        v = np.float32(0.0)
    v = min(v, top)
    return int(v)


@kernel
def grow(a):
    """a followed by as many uninitialised entries (a 1-D output buffer doubled)."""
    return np.concatenate((a, np.empty_like(a)))
