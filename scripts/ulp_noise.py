"""
A pytest plugin: NumPy's sin, cos and exp, as musculo_ros calls them, off by up to 4 ULP.

Evidence that no test depends on the last bits of NumPy's maths library: a
SIMD one (SVML on an Intel CPU with AVX-512) may round otherwise than this
machine's. The offset is a fixed function of the argument's bits, as a real
library's error is, so the same input gives the same output every time.
Used by ``scripts/portability.sh`` (``pytest -p ulp_noise``, with
``scripts/`` on ``PYTHONPATH``); not part of ``make test``.
"""

import importlib
import pkgutil
import types

import musculo_ros
import numpy

ULPS = 4
# Modules that call NumPy's maths; the nodes and the CAN layer do not integrate.
SKIPPED = ('musculo_ros.nodes', 'musculo_ros.can')


def _offset(ufunc):
    def call(x, *args, **kwargs):
        out = ufunc(x, *args, **kwargs)
        values = numpy.asarray(out)
        if values.dtype != numpy.float64:
            return out
        bits = numpy.ascontiguousarray(numpy.asarray(x, dtype=float)).view(numpy.uint64)
        bits = numpy.broadcast_to(bits.reshape(numpy.shape(x)), values.shape)
        # A multiplicative hash of the argument's bits picks the offset in [-ULPS, ULPS].
        steps = ((bits * numpy.uint64(0x9E3779B97F4A7C15)) >> numpy.uint64(60)).astype(
            numpy.int64) % (2 * ULPS + 1) - ULPS
        moved = numpy.where(numpy.isfinite(values),
                            values + steps * numpy.spacing(numpy.abs(values)), values)
        return numpy.float64(moved) if values.ndim == 0 else moved
    return call


def _numpy_with_offsets():
    proxy = types.ModuleType('numpy_with_ulp_offsets')
    proxy.__dict__.update({k: v for k, v in vars(numpy).items() if not k.startswith('__')})
    for name in ('sin', 'cos', 'exp'):
        setattr(proxy, name, _offset(getattr(numpy, name)))
    return proxy


def pytest_configure(config):
    """Give every musculo_ros module that imports NumPy as ``np`` the offset functions."""
    proxy = _numpy_with_offsets()
    for info in pkgutil.walk_packages(musculo_ros.__path__, 'musculo_ros.'):
        if info.name.startswith(SKIPPED):
            continue
        try:
            module = importlib.import_module(info.name)
        except ImportError:  # an optional peer (MuJoCo) not installed
            continue
        if getattr(module, 'np', None) is numpy:
            module.np = proxy
