"""`hipjax fit`, the command line of the calibration: `command` (argparse
only, registered through the hipjax.commands entry point), `lsq` (least
squares) and `bayes` (MAP and NUTS)."""
