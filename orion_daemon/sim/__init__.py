"""orion-sim: pure, clock-free simulation models (arm plant, vehicle, navigation, master arm).

Nothing in this package touches CAN or asyncio; every model is stepped or
sampled with an explicit time and is deterministic for a seed. The CAN
front-end and the runner sit on top of these models.
"""
