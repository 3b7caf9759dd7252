"""Processes that wire the parts together over the bus (robot node, console, recorder)."""
