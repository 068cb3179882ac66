"""Status codes the step kernel reports in ``info[1]`` (it never raises; ``Simulation.account`` turns
them into a grown contact table or an error naming the step and the disc)."""

STATUS_OK = 0
STATUS_OVERFLOW = 1        # detail = number of pairs the Verlet list needs
STATUS_NONFINITE = 2       # detail = index of the first disc with a non-finite state
STATUS_ESCAPED = 3         # detail = index of the first disc whose centre left the walls
STATUS_CELL_TOO_SMALL = 4  # a periodic cell narrower than periodic.MIN_CELLS pair reaches (found at a Verlet
                           # build: the deformation a list allows, under skin / reach, keeps the minimum image)
