"""mitvol's integrator plugins (one per module)."""
