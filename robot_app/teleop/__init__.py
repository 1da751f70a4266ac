"""Interactive recording: one real-time teleop core and its front ends (PyBullet window, browser pad)."""
