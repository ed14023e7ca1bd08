"""The CAN edge, the DBC codec (with CRC and alive counters) and raw log files.

The only package that imports python-can; it knows nothing of the motion pipeline.
"""
