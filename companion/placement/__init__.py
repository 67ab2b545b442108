"""Static placement (paper Sec. 4.1): PSO (Eq. 17), multistart, and the batched J_z
objective."""
