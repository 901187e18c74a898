"""One-pass evaluation (OPE) toolkit: dataset readers, pysot-convention metrics, runner, plots, CLI.

`followme eval --dataset DIR --tracker nano --tracker mil` is the command-line entry point (tracker.eval.cli).
"""
