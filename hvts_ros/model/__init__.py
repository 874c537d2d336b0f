"""Pure numerics of the hydraulic valve timing system model (no ROS imports).

numba's on-disk cache only checks the source file of each compiled function, not
the files it calls into, so an edit of equations.py would leave a stale compiled
integrator behind. The cache therefore lives in a folder named after a digest of
all model sources: $HVTS_NUMBA_CACHE (default ~/.cache/hvts_ros/numba)/<digest>.
"""
import hashlib
import os
from pathlib import Path

import numba

_here = Path(__file__).resolve().parent
_digest = hashlib.sha256(b''.join(p.read_bytes() for p in sorted(_here.glob('*.py')))).hexdigest()[:16]
_base = os.environ.get('HVTS_NUMBA_CACHE') or os.path.join(Path.home(), '.cache', 'hvts_ros', 'numba')
numba.config.CACHE_DIR = os.path.join(_base, _digest)
