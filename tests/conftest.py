"""Test-session settings."""

import atexit
import os
import shutil
import subprocess
import sys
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

#: Builds the compiled code of one registered task's controller and plant into the cache (what the env's first
#: reset would build), nothing else: no plan, no repetition.
_BUILD = """
import sys
import numpy as np
from winding_env import version_kwargs
from winding_env.envs.config import config_from_kwargs
from winding_env.nmpc import TrackingNMPC
from winding_env.plant import PybulletPlant
config = config_from_kwargs(**version_kwargs(sys.argv[1]))
TrackingNMPC(config.controller)
PybulletPlant(config.plant, np.array(config.task.tcp_offset)).close()
"""

_builds: list[subprocess.Popen] = []


def pytest_configure(config):
    """In the controller of a parallel run (pytest-xdist's ``-n``), compile the NMPC code of v0 and v1, one
    process each, while the workers start and collect. Most tests need one of the two: without this, the
    first worker to need one compiles it while the other waits on its lock. The cache's locks make a worker
    that needs it sooner wait for the build instead of starting another; a build that fails leaves the work
    to the tests, which report it."""
    if os.environ.get("PYTEST_XDIST_WORKER") or not getattr(config.option, "numprocesses", None):
        return
    for env_id in ("TetraWinding-v0", "TetraWinding-v1"):
        _builds.append(subprocess.Popen([sys.executable, "-c", _BUILD, env_id], stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL))


def pytest_unconfigure(config):
    for build in _builds:
        build.wait()
