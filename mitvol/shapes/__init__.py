"""Shapes: mitvol's Mitsuba shape plugins."""
