"""Evaluation stage (DESIGN section 5): text metrics, Lingo-Judge, planning metrics.

Nothing here yet."""
