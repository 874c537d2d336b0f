"""The ECU's offline tables kept on disk: the feed-forward's runs of the physics core (delay
tables, supply sensitivities, the hold branch, gas-load delays), the full-lift speed limit and
the integrator's accuracy estimate are pure functions of their arguments and of this package's
code, and cost 0.3 to 1 s of CPU each. Every ECU process, every plant process that checks its
dt and every bench (its speed check) would otherwise run them again at its start.

``@offline_table`` keeps a function's results in
<cache base>/tables-<digest>/<function>/<key>.pkl, where the cache base is the numba kernels'
(hvts_ros.model.CACHE_BASE: $HVTS_NUMBA_CACHE, <virtualenv>/numba-cache or ~/.cache/hvts_ros/numba), the
digest covers every source file of the hvts_ros package, the numpy, numba and llvmlite versions and the
host CPU (its name and features: the compiled kernels' rounding may differ between CPUs), and
the key is a digest of the arguments' exact values (floats by their bits, mappings in sorted
order, dataclasses field by field). A result read back is the one computed, bit for bit
(pickle keeps floats exact; tested); each file carries the SHA-256 of its pickle, so that a
damaged one (a bit flipped, a cut write) is computed again and written anew, like one that
cannot be read. An exception is not kept. A folder that cannot be written leaves the function
as it is (computed each time), which is all a cache may cost. Writes go to a file of the
writer's own (its mode as the umask gives, like the kernels' files) renamed into place, so that
processes computing the same table at once each read a whole one. Old folders (other code) are
left in place, as numba leaves its own: a few hundred kB each.

HVTS_TABLE_CACHE=off computes every table afresh (in-process caches only).
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import os
import pickle
import secrets
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent.parent  # hvts_ros (the ECU's and sweep's functions too)


@functools.lru_cache(maxsize=None)
def cache_folder() -> Path | None:
    """The folder of this code's tables (None: HVTS_TABLE_CACHE=off)."""
    if os.environ.get('HVTS_TABLE_CACHE', '').lower() in ('off', '0', 'no', 'false'):
        return None
    import llvmlite
    import llvmlite.binding as llvm
    import numba
    import numpy

    from . import CACHE_BASE
    h = hashlib.sha256()
    for p in sorted(_PACKAGE.rglob('*.py')):
        h.update(str(p.relative_to(_PACKAGE)).encode() + b'\0' + p.read_bytes() + b'\0')
    h.update(f'{numpy.__version__} {numba.__version__} {llvmlite.__version__}'.encode())
    h.update(llvm.get_host_cpu_name().encode() + b'\0' + llvm.get_host_cpu_features().flatten().encode())
    return Path(CACHE_BASE) / f'tables-{h.hexdigest()[:16]}'


def _canon(x):
    """An exact, order-independent form of an argument for the key."""
    if isinstance(x, float):
        return ('f', x.hex() if math.isfinite(x) else repr(x))
    if isinstance(x, (bool, int, str, bytes)) or x is None:
        return (type(x).__name__, x)
    if isinstance(x, dict):
        return ('d', tuple(sorted((_canon(k), _canon(v)) for k, v in x.items())))
    if isinstance(x, (list, tuple)):
        return ('s', tuple(_canon(v) for v in x))
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return (type(x).__qualname__, tuple((f.name, _canon(getattr(x, f.name))) for f in dataclasses.fields(x)))
    if hasattr(x, 'dtype') and hasattr(x, 'tolist'):  # a numpy scalar or array
        return ('a', str(x.dtype), getattr(x, 'shape', ()), _canon(x.tolist()))
    raise TypeError(f'offline_table: no exact key for an argument of type {type(x).__name__}')


def table_key(fn, args, kwargs) -> str:
    """The file name of fn's result for these arguments (a digest of their exact values)."""
    canon = (fn.__module__, fn.__qualname__, _canon(args), _canon(kwargs))
    return hashlib.sha256(repr(canon).encode()).hexdigest()[:32]


def offline_table(fn):
    """fn's results kept on disk (the module docstring): a call reads the result computed by any
    earlier call with the same arguments and code, or computes and writes it."""
    @functools.wraps(fn)
    def cached(*args, **kwargs):
        folder = cache_folder()
        if folder is None:
            return fn(*args, **kwargs)
        path = folder / fn.__qualname__ / f'{table_key(fn, args, kwargs)}.pkl'
        try:
            data = path.read_bytes()
            if hashlib.sha256(data[32:]).digest() == data[:32]:  # (a damaged file is computed anew)
                return pickle.loads(data[32:])
        except Exception:  # (none yet, or unreadable: computed and written anew)
            pass
        value = fn(*args, **kwargs)
        payload = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            # a name of this writer's own, opened as a new file (its mode as the umask says, like
            # the kernels' cache), renamed into place once whole
            tmp = path.with_name(f'.{path.stem}.{os.getpid()}.{secrets.token_hex(4)}.tmp')
            try:
                with open(tmp, 'xb') as f:
                    f.write(hashlib.sha256(payload).digest() + payload)
                os.replace(tmp, path)
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
        except OSError:
            pass  # a folder that cannot be written: computed each time
        return value
    cached.uncached = fn
    return cached
