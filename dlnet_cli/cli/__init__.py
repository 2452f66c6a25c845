"""The command line: one module per command, each a thin Typer wrapper over plain functions."""
