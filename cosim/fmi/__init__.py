"""The only fmpy-aware code: archive checks and the FMU plant adapter."""
