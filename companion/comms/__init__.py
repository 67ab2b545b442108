"""The communication model (paper Sec. 3): obstruction lengths, the Rayleigh link
cost, the spanning tree and its metrics, and the network evaluation that ties them."""
