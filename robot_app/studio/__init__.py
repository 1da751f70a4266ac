"""The studio: teach, learn and watch the robot draw, live, in one browser page."""
