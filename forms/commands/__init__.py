"""The model's subcommands of `granular-bif` (argument parsing and output; the work is in the model's modules)."""
