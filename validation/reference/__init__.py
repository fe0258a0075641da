"""The committed Monte Carlo reference, shipped as package data (srhc_pde.resources)."""
