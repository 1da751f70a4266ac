"""Kinematics and control of the Panda with its pen (Pinocchio + numpy, no simulator)."""
