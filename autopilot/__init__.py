"""The autopilot process (`hil-autopilot`). Importing it first gives numba a writable cache folder when the
installed code is read-only (autopilot.numba_cache), so a companion computer's read-only root can run it."""

from autopilot.numba_cache import place_numba_cache

place_numba_cache()
