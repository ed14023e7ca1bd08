"""Recording every bus to candump logs and replaying a log through a real daemon."""
