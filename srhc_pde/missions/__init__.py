"""Missions: the mission file, the field cache, the fields of a mission's legs, the mission
evaluation (``srhc-pde mission``) and the controller comparison."""
