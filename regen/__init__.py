"""The `regen` command line: one parser over the packages' commands (vehicle, regen_env, agents, hardware).

It sits above them all, so no package below imports it: `regen --help`, or `python -m regen`."""
