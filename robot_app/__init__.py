"""robot_app package."""
