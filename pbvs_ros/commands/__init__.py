"""Subcommands of the `pbvs` command, one module each (`add_arguments`, `run`)."""
