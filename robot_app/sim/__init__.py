"""The simulated cell: the only package that imports pybullet."""
