"""Test-session settings."""

import atexit
import os
import shutil
import tempfile

# Caches (planned references, compiled NMPC code) of this test session, not the user's: every run
# plans and compiles afresh, as on a new machine. The directory is removed when the session ends
# (unless TETRAWINDING_CACHE was set by the caller, e.g. to reuse a warm cache). Under pytest-xdist
# this runs first in the controller, whose workers inherit the variable: they share one cache (its
# entries are written under file locks), and only the controller removes it.
if "TETRAWINDING_CACHE" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="tetrawinding-test-cache-")
    os.environ["TETRAWINDING_CACHE"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
