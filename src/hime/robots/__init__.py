"""Robots: the WidowX-250 on a Dynamixel bus, its cameras, the bus emulator, and sim-dxl.

Modules are imported on use (`from hime.robots.widowx import WidowX`) so that importing
`hime.robots` does not pull OpenCV or the SDK into processes that only simulate.
"""
