"""The Warp particle core: kernels, neighbour lists, model/state, forces and the step driver."""

import warp as wp

# Module-load chatter would bury the progress bar and tables; errors still surface as exceptions.
wp.config.quiet = True
