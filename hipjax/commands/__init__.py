"""The `hipjax` subcommands, one module each (its parser and its handler):
predict, reproduce, sensitivity, sobol, population, floor_design, rig,
protector_design; _common holds the conventions they share (hipjax.cli
assembles them)."""
