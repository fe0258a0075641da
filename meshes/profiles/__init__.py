"""Robot profiles shipped as package data (srhc_pde.resources)."""
