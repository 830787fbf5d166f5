"""Subcommands of `groundstation`, one module each; the CLI finds them by listing this package.

A command module is named like its command (`my_cmd.py` gives `my-cmd`), its docstring's first
line is the command's help, and it defines

    add_arguments(parser: argparse.ArgumentParser) -> None
    run(args: argparse.Namespace) -> int      # the exit status

Every module is imported to build the parser, so keep heavy imports inside `run`. A
`ConfigError` raised by `run` is shown as one line with exit status 2.
"""
