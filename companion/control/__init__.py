"""The NMPC (paper Sec. 4.2): the fixed-wing model, the command grid, the cost, the
planning problem, the airspace constraints, the wind and the planners."""
