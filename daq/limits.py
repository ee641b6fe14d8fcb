"""Bounds of what the bench is asked to record (plain constants, no imports: a command checks
its input against them before loading anything heavy)."""

MAX_DURATION_S = 7200.0
"""The longest decay recorded: the bench records up to 20 minutes; two hours is the hard limit."""
