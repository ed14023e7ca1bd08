"""The motion pipeline, pure: predictor -> compensation -> IK -> jerk-limited output.

No CAN, no asyncio, no clock: every function takes the time it works for.
"""
