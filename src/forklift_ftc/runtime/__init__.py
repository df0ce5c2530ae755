"""The run-time kernels (theory §6): the step's one definition and its printers, the compiled
loops, the lane kernels, the schema of their flat arrays.

numba's file cache (``cache=True``) keys a compiled function on its own source file, but the
kernels here compile the schema's constants and the jitted helpers of this package's other
modules into their code: after a change to ``schema.py`` alone, ``parity.py``'s cache would still
hold code built for the old layout (it happened).  So the functions of this package are cached
beside their source as usual, under a stamp that is the hash of every module of this package
(the locators ``_install_locator`` puts before numba's own, in numba's order: a given
``NUMBA_CACHE_DIR``, else ``__pycache__``, else the user-wide cache): a change to any of them recompiles all of them.  Generated lane
kernels carry their dependencies' hash in their module names (:func:`.batch_kernel.kernel_for`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

_HERE = Path(__file__).resolve().parent


def _package_digest() -> bytes:
    """sha256 of this package's modules (names and contents), in name order."""
    h = hashlib.sha256()
    for f in sorted(_HERE.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.digest()


def _install_locator() -> None:
    try:
        import numba
        from numba.core import caching
    except ImportError:                                  # pragma: no cover (numba is a dependency)
        return
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    names = (["UserProvidedCacheLocator"] if numba.config.CACHE_DIR else []) + ["InTreeCacheLocator",
                                                                                "UserWideCacheLocator"]
    bases = [getattr(caching, n, None) for n in names]
    if impl is None or not isinstance(getattr(impl, "_locator_classes", None), list) or None in bases:
        return                                           # another numba: its own stamps (per file)
    if any(getattr(c, "_forklift_ftc", False) for c in impl._locator_classes):
        return
    digest = _package_digest()

    def stamped(base):
        class _PackageStampLocator(base):
            """numba's locator ``base`` for this package's modules, stamped with the package's hash."""

            _forklift_ftc = True

            @classmethod
            def from_function(cls, py_func, py_file):
                try:
                    inside = Path(py_file).resolve().parent == _HERE
                except (OSError, ValueError):
                    return None
                return super().from_function(py_func, py_file) if inside else None

            def get_source_stamp(self):
                return hashlib.sha256(super().get_source_stamp() + digest).digest()

        return _PackageStampLocator

    impl._locator_classes[:0] = [stamped(b) for b in bases]   # the user's NUMBA_CACHE_DIR first, as numba's order


_install_locator()
