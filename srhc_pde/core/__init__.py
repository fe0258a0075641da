"""The numpy-only core: everything the robot imports.

Specs (model, domain, grid, goal patch), fields and their evaluation, robot profiles and
commands, legs, the switching controller, pure pursuit and controller bundles. Modules here
import only each other, numpy and the standard library (``tests/test_architecture.py``).
"""
