"""LiMo (Less Is More) visual navigation for LeRobot."""
