"""Leg design: the pantograph leg matched to a SLIP template (thesis chapter 4)."""
