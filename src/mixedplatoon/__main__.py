"""`python -m mixedplatoon` is the `mixedplatoon` command."""

from mixedplatoon.cli import main

main()
