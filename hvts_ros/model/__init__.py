"""Pure numerics of the hydraulic valve timing system model (no ROS imports).

numba's on-disk cache only checks the source file of each compiled function, not
the files it calls into, so an edit of equations.py would leave a stale compiled
integrator behind. The cache therefore lives in a folder named after a digest of
all model sources: $HVTS_NUMBA_CACHE/<digest>; without that variable, <virtualenv>/numba-cache
in a virtualenv (the README's .venv: `make bench` and `.venv/bin/hvts` compile once for both),
else ~/.cache/hvts_ros/numba.
"""
import hashlib
import os
import sys
from pathlib import Path

import llvmlite.binding as _llvm
import numba

# The batched right-hand side (equations.rhs_range) reads and writes its structure-of-arrays
# blocks through several arrays; LLVM's loop vectorizer needs a runtime overlap check per
# pair of them and gives up past 8 by default (then the valves run one at a time). The
# checks are cheap next to the loop body. The options are global to LLVM in this process
# and only change what LLVM may vectorise, not results (strict IEEE, no fast-math).
_llvm.set_option('', '-runtime-memory-check-threshold=4096')
_llvm.set_option('', '-vectorize-memory-check-threshold=4096')

_here = Path(__file__).resolve().parent
_digest = hashlib.sha256(b''.join(p.read_bytes() for p in sorted(_here.glob('*.py')))).hexdigest()[:16]
# the base folder of the kernels' cache, and of the offline tables' (offline_cache)
CACHE_BASE = os.environ.get('HVTS_NUMBA_CACHE') or (
    os.path.join(sys.prefix, 'numba-cache') if sys.prefix != sys.base_prefix
    else os.path.join(Path.home(), '.cache', 'hvts_ros', 'numba'))
numba.config.CACHE_DIR = os.path.join(CACHE_BASE, _digest)
