"""mitvol's integrator plugins (one per module), their helpers, and ``rays.march_rays``:
chosen rays through an integrator's ``sample()``, for tests and benchmarks."""
