"""The HTTP APIs: the experimenter's admin routes and the participant's routes."""
