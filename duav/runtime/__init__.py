"""The dataflow runtime: graph model, launcher, Node base, Zenoh sessions, record/replay.

This is the only duav package that imports zenoh.
"""
