"""The world: robot dynamics (eq. 1), target and obstacle motion, and obstacle sensing."""
