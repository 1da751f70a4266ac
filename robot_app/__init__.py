"""robot_app: learn provably stable drawing motions and execute them on a simulated Franka."""

__version__ = "0.1.0"
