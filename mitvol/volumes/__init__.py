"""Volumes: mitvol's Mitsuba volume plugins and its procedural demo volumes."""
