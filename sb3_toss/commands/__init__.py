"""Subcommands of ``sb3-toss``: one module each, with ``register(subparsers)``."""
