"""``python -m ferrofem`` is the ``ferrofem`` command."""

from .cli import run_command

run_command()
