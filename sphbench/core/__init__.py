"""The Warp particle core: kernels, neighbour lists, model/state, forces and the step driver."""

import warp as wp

# Module-load chatter would bury the progress bar and tables; warnings and errors still show.
# Warp releases before its logger (log_level) read config.quiet; later ones have no such setting.
if hasattr(wp.config, "quiet"):
    wp.config.quiet = True
if hasattr(wp, "LOG_WARNING"):
    wp.config.log_level = wp.LOG_WARNING
