"""Versions that name what a result was made with.

``SIM_VERSION`` names the simulator's results: the settled shape that a control step reaches from a given
state and command, with the default scene and options. Bump it by hand in any change that moves a settled
shape (a new line search, other default options, another step rule); ``tests/test_golden.py`` fails when the
settled feature points of fixed TCP paths move by more than 1e-9 m while the version stays the same.
Goal sets and shipped agents record the version they were made with, and loading one from another version
is an error that says how to regenerate it.
"""

#: Simulator version: bumped by hand when a change moves a settled shape (see the module docstring).
SIM_VERSION = 1
