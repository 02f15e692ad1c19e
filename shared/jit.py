"""Compiled kernels: numba's njit, cached on disk, with a cache that knows what it calls.

numba checks a cached kernel against its own source file alone. A kernel that calls a
compiled law from another module, or reads a constant computed in one (the controller's
tick reads its parameter slots and output offsets from the component table), would go
on running the old code after that module changed, until its own file changed too.
`kernel(*depends)` adds the contents of the modules it depends on to the stamp numba
checks, so that its cache is stale as soon as any of them changes.
"""

from __future__ import annotations

import hashlib
import inspect
from collections.abc import Callable
from types import ModuleType

from numba import njit


def fingerprint(modules: tuple[ModuleType, ...]) -> str:
    """A digest of the modules' source files' contents."""
    digest = hashlib.sha1()
    for module in modules:
        with open(inspect.getfile(module), "rb") as f:
            digest.update(f.read())
    return digest.hexdigest()


def kernel(*depends: ModuleType, **options) -> Callable:
    """njit(cache=True, nogil=True, **options), whose cache is stale when its own file or
    a module in `depends` changes."""

    def compile_cached(fn: Callable) -> Callable:
        dispatcher = njit(cache=True, nogil=True, **options)(fn)
        if depends:
            # numba's index file holds (source stamp, overloads) and is thrown away when the
            # stamp differs; the stamp is numba's (the file's mtime and size) and ours.
            index = dispatcher._cache._cache_file
            index._source_stamp = (index._source_stamp, fingerprint(depends))
        return dispatcher

    return compile_cached
