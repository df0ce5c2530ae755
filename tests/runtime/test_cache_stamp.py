"""numba's cache of this package's kernels is stamped with the hash of every runtime module
(runtime/__init__.py): a change to one module (the schema) invalidates the caches of the others."""

from __future__ import annotations

import hashlib

from numba import njit
from numba.core import caching

import forklift_ftc.runtime as R
from forklift_ftc.runtime import kernel, parity


def test_runtime_kernels_are_stamped_with_the_package_hash():
    digest = R._package_digest()
    for fn in (kernel.run, parity.parity_replay):
        loc = fn._cache._impl.locator
        assert getattr(loc, "_forklift_ftc", False)
        own = caching._SourceFileBackedLocatorMixin.get_source_stamp(loc)     # numba's per-file stamp
        assert loc.get_source_stamp() == hashlib.sha256(own + digest).digest()


def test_functions_outside_the_package_keep_numbas_own_locator():
    @njit(cache=True)
    def f(x):                                            # defined in this test file
        return x + 1.0

    assert f(1.0) == 2.0
    assert not getattr(f._cache._impl.locator, "_forklift_ftc", False)
