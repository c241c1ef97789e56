"""Integration engines.

Each turns a :class:`~mtnftc.closed_loop.ClosedLoop` into a
:class:`~mtnftc.engines._trajectory.Trajectory`.
"""
