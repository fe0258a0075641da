"""The canonical domains, the wall-course mission and robot profiles, shipped as package data (srhc_pde.core.resources)."""
