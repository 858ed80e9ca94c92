"""A robot's controller: the obstacle, neighbour and target forces of eqs. 8-18 and 22-24."""
