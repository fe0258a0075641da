"""The PDE numerics: stencils and schemes, assembly, sweeps and orderings, solvers, the field
solve, goal patches, the closed-loop PDE and the best policy (numpy, scipy, pyamg)."""
