"""Monte Carlo: confidence intervals, the Feynman–Kac path kernel, field estimates by sampling,
and the mission simulator that judges controllers."""
